"""The ``airpulse`` command: one entry point for every AirPulse tool.

Each sub-command lives in its own module and is imported only when used
(:class:`airpulse_bringup.dispatch.Dispatcher`, which ``airpulse bench`` uses too).
"""

from __future__ import annotations

import sys

from airpulse_bringup.dispatch import Commands, Dispatcher

# name -> (module:function, one-line help)
COMMANDS: Commands = {
    'sim': ('airpulse_bringup.flight.director:sim_main',
            'fly the simulated robot closed-loop (the main job)'),
    'fly': ('airpulse_bringup.flight.director:fly_main', 'fly the real board: the graph on --port URL'),
    'run': ('airpulse_bringup.flight.director:run_main', 'start one node as `ros2 run` would'),
    'import-csv': ('airpulse_bringup.analysis.import_csv:main',
                   'convert a legacy ground-station CSV to a bag'),
    'report': ('airpulse_bringup.analysis.report:main', 'flight report figures and summary from a bag'),
    'bag': ('airpulse_bringup.recording.cli:main', 'bag utilities: `bag repair BAG`, `bag info BAG`'),
    'estimate': ('airpulse_bringup.analysis.estimate_offline:main', 'the estimator offline over a flight'),
    'phase-average': ('airpulse_bringup.analysis.phase_average:main',
                      'wingbeat phase-averaged waveform of a topic'),
    'identify': ('airpulse_bringup.analysis.identify:main', 'closed-loop continuous-time OE identification'),
    'compare': ('airpulse_bringup.analysis.compare:main', 'a simulated flight against a real one (twin fit)'),
    'calibrate': ('airpulse_bringup.analysis.calibrate:main',
                  "fit the plant's uncertain parameters to real flights (closed-loop replay)"),
    'bench': ('airpulse_bringup.benches.bench:main', 'benchmarks (`airpulse bench list`)'),
}


DISPATCHER = Dispatcher('airpulse', COMMANDS, 'usage: airpulse COMMAND [args...]', 'commands:',
                        "`airpulse COMMAND --help` for a command's options.")


def usage() -> str:
    return DISPATCHER.usage()


def main(argv: list[str] | None = None) -> int:
    return DISPATCHER.main(argv)


if __name__ == '__main__':
    sys.exit(main())
