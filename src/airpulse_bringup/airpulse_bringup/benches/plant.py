"""``airpulse bench plant``: the sim_board plant's speed against real time.

Simulates a 20 s open-loop flight at the nominal rhythm (3.25 Hz, zeta 45 deg,
delta 0, servo commands at 100 Hz, the default 2 ms plant step) and prints the
speed factor (simulated seconds per second, wall clock and process CPU time)
next to the target (>= 50x), with the flight's accelerometer (through
the IMU model at 100 Hz), pitch and power statistics next to the paper's
(Results "Demonstration of undulatory free flight") and the real flight log
``flight_logs/pitch_offset_trial2.csv`` (legacy mounting applied).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from airpulse_bridge.sim.plant import (
    NOMINAL_AMPLITUDE_RAD,
    NOMINAL_FREQUENCY_HZ,
    Plant,
    PlantParams,
    star_phase_command,
)
from airpulse_bridge.sim.sensors import Imu, PowerModel

TARGET_SPEED = 50.0
G = 9.81


def _stats(pitch_rad: np.ndarray, acc: np.ndarray, rate_hz: float = 100.0) -> dict:
    p = np.degrees(pitch_rad)
    cyc = int(round(rate_hz / NOMINAL_FREQUENCY_HZ))
    pp = np.median([np.ptp(p[i:i + cyc]) for i in range(0, len(p) - cyc, cyc)])
    spec = np.abs(np.fft.rfft(p - p.mean()))
    freq = np.fft.rfftfreq(len(p), 1.0 / rate_hz)
    mag = np.linalg.norm(acc, axis=1) / G
    return {'pp': pp, 'pitch_mean': p.mean(), 'pitch_std': p.std(), 'f_pitch': freq[np.argmax(spec)],
            'acc_mean': mag.mean(), 'acc_std': mag.std(), 'acc_max': mag.max(),
            'fwd': (acc[:, 0].mean() / G, acc[:, 0].std() / G),
            'up': (acc[:, 2].mean() / G, acc[:, 2].std() / G)}


def run(duration: float, dt: float) -> dict:
    plant = Plant(PlantParams(dt=dt))
    cmd = star_phase_command(NOMINAL_AMPLITUDE_RAD, 0.0, 0.0, NOMINAL_FREQUENCY_HZ)
    cal = plant.calibration
    per_cmd = max(1, int(round(0.01 / dt)))
    n = int(round(duration * 100))
    pitch = np.empty(n)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(n):
        y = cmd(k * 0.01)
        plant.set_servo_pulses(cal.angle_to_pulse(y, 0), cal.angle_to_pulse(y, 1))
        plant.step(per_cmd)
        pitch[k] = plant.pitch
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    # the same flight again through the IMU model (not timed: the plant's speed is the target)
    plant = Plant(PlantParams(dt=dt))
    imu = Imu(100.0, seed=1)
    acc = np.empty((n, 3))
    for k in range(n):
        y = cmd(k * 0.01)
        plant.set_servo_pulses(cal.angle_to_pulse(y, 0), cal.angle_to_pulse(y, 1))
        for _ in range(per_cmd):
            plant.step()
            imu.accumulate(plant.specific_force, plant.omega)
        acc[k] = imu.sample(plant.t).accel
    out = _stats(pitch[n // 4:], acc[n // 4:])
    out.update(wall=wall, speed=duration / wall, cpu_speed=duration / max(cpu, 1e-9),
               power=PowerModel().mean_power_of(plant))
    return out


def flight_log_stats() -> dict | None:
    """The same statistics of the real flight (None if the log is unavailable)."""
    from airpulse_bringup.analysis.errors import AnalysisError
    from airpulse_bringup.analysis.legacy_log import example_log, read_legacy_csv

    try:
        log = read_legacy_csv(example_log())
        _, acc = log.body_accel_mps2()
        _, pitch = log.body_pitch_rad()
        _, cur_l = log.signal('adc')
        _, cur_r = log.signal('vol')
    except AnalysisError:  # the benchmark still reports the plant
        return None
    ok = np.all(np.isfinite(acc), axis=1)
    out = _stats(pitch[np.isfinite(pitch)], acc[ok])
    cur = cur_l + cur_r
    out['power'] = float(np.nanmean(cur)) / 1000.0 * 8.2
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='airpulse bench plant', description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=20.0, help='simulated flight [s] (20)')
    ap.add_argument('--dt', type=float, default=PlantParams.dt, help=f'plant step [s] ({PlantParams.dt})')
    args = ap.parse_args(argv)
    r = run(args.duration, args.dt)
    lg = flight_log_stats()

    def log(key, fmt):
        if lg is None:
            return 'n/a'
        v = lg[key]
        return fmt(v)
    rows = [
        ('speed factor vs real time (wall clock)', f"{r['speed']:.1f}x", f'>= {TARGET_SPEED:.0f}x', ''),
        ('speed factor (process CPU time)', f"{r['cpu_speed']:.1f}x", f'>= {TARGET_SPEED:.0f}x', ''),
        (f'wall time for a {args.duration:g} s flight', f"{r['wall']:.3f} s",
         f'<= {args.duration / TARGET_SPEED:.3f} s', ''),
        ('body pitch p-p per wingbeat', f"{r['pp']:.1f} deg", '40-80 deg (~70)',
         log('pp', lambda v: f'{v:.1f} deg')),
        ('dominant pitch frequency', f"{r['f_pitch']:.2f} Hz", '3.25 Hz',
         log('f_pitch', lambda v: f'{v:.2f} Hz')),
        ('body pitch mean / std', f"{r['pitch_mean']:.1f} / {r['pitch_std']:.1f} deg", '-34..-6 deg ref',
         log('pitch_mean', lambda v: f"{v:.1f} / {lg['pitch_std']:.1f} deg")),
        ('|accel| mean +- std', f"{r['acc_mean']:.2f} +- {r['acc_std']:.2f} g", '1.594 +- 0.816 g',
         log('acc_mean', lambda v: f"{v:.2f} +- {lg['acc_std']:.2f} g")),
        ('|accel| peak', f"{r['acc_max']:.2f} g", '5.475 g', log('acc_max', lambda v: f'{v:.2f} g')),
        ('forward accel mean +- std', '{:.2f} +- {:.2f} g'.format(*r['fwd']), '0.32 +- 1.027 g',
         log('fwd', lambda v: '{:.2f} +- {:.2f} g'.format(*v))),
        ('vertical accel mean +- std', '{:.2f} +- {:.2f} g'.format(*r['up']), '0.74 +- 1.203 g',
         log('up', lambda v: '{:.2f} +- {:.2f} g'.format(*v))),
        ('servo power (mean)', f"{r['power']:.2f} W", '5.87-6.04 W', log('power', lambda v: f'{v:.2f} W')),
    ]
    head = ('quantity', 'plant', 'paper', 'flight log trial2')
    widths = [max(len(row[i]) for row in [head, *rows]) for i in range(4)]
    print('  '.join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
    for row in rows:
        print('  '.join(c.ljust(w) for c, w in zip(row, widths, strict=True)))
    ok = r['speed'] >= TARGET_SPEED
    print(f"\nspeed target {'met' if ok else 'NOT met'} on the wall clock ({math.floor(r['speed'])}x vs "
          f"{TARGET_SPEED:.0f}x; the machine is shared, the CPU-time factor is {r['cpu_speed']:.0f}x). "
          'Flight log: whole log, legacy mounting applied, power from adc+vol at 8.2 V.')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
