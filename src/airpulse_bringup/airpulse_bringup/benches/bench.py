"""``airpulse bench NAME``: the project's benchmarks, each printing a table.

Speed and memory targets are measured here, side by side with the reference
they are compared to, never by timed assertions in tests.
"""

from __future__ import annotations

from airpulse_bringup.dispatch import Commands, Dispatcher

BENCHMARKS: Commands = {
    'estimator': ('airpulse_estimator.bench:main',
                  'Madgwick and Madgwick+RLS cost and accuracy vs imufusion and ahrs'),
    'cpg': ('airpulse_cpg.bench:main', 'servo/command timing jitter at 100 Hz and 1 kHz'),
    'plant': ('airpulse_bringup.benches.plant:main', 'simulated-board plant speed vs real time'),
    'recorder': ('airpulse_bringup.benches.recorder:main', 'recorder sustained rate with the IMU at 1 kHz'),
    'firmware': ('airpulse_bringup.benches.firmware:main',
                 'board firmware core per-cycle cost, MicroPython VM vs CPython; the ESP32-S3 budget'),
    'latency': ('airpulse_bringup.benches.latency:main',
                'IMU-in to SERVO_CMD-out latency, both process models'),
    'sim-speed': ('airpulse_bringup.benches.sim_speed:main',
                  'achieved speed of airpulse sim --speed max, both process models, vs the plant alone'),
}


DISPATCHER = Dispatcher('airpulse bench', BENCHMARKS, 'usage: airpulse bench NAME [args...] | all',
                        'benchmarks:', help_words=('-h', '--help', 'list'))


def main(argv: list[str]) -> int:
    if not argv or argv[0] in DISPATCHER.help_words:
        print(DISPATCHER.usage())
        return 0
    names = list(BENCHMARKS) if argv[0] == 'all' else [argv[0]]
    status = 0
    for name in names:
        if not DISPATCHER.known(name):
            return 2
        print(f'== {name}: {BENCHMARKS[name][1]}', flush=True)
        status |= DISPATCHER.run(name, argv[1:] if argv[0] != 'all' else [])
    return status
