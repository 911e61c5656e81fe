"""The ``airpulse`` command: one entry point for every AirPulse tool.

Each sub-command lives in its own module and is imported only when used
(:class:`airpulse_bringup.dispatch.Dispatcher`, which ``airpulse bench`` uses too).
"""

from __future__ import annotations

import sys

from airpulse_bringup.dispatch import Commands, Dispatcher

# name -> (module:function, one-line help)
COMMANDS: Commands = {
    'sim': ('airpulse_bringup.flight.commands:sim_main',
            'fly the simulated robot closed-loop (the main job)'),
    'fly': ('airpulse_bringup.flight.commands:fly_main', 'fly the real board: the graph on --port URL'),
    'run': ('airpulse_bringup.flight.commands:run_main', 'start one node as `ros2 run` would'),
    'arm': ('airpulse_bringup.flight.arm_cli:main',
            'arm (or `--off`: disarm) the controller of a `ros2 launch` graph as its flight director'),
    'firmware': ('airpulse_bringup.flight.firmware_deploy:main',
                 'the board firmware: `firmware deploy --port PORT` (mpremote)'),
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


def _input_errors() -> tuple[type[BaseException], ...]:
    """What a command raises for bad input: each subpackage's error class, and OSError (a file
    that cannot be opened, read or written, a full disk); the message names the file."""
    from airpulse_bringup.analysis.errors import AnalysisError
    from airpulse_bringup.recording.errors import BagError

    return (AnalysisError, BagError, OSError)


def main(argv: list[str] | None = None) -> int:
    """``airpulse COMMAND ...``; bad input ends every command here in one line and exit 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return DISPATCHER.main(argv)
    except _input_errors() as exc:  # evaluated only when something was raised
        name = argv[0] if argv else 'airpulse'
        if name == 'bag' and len(argv) > 1:
            name = f'bag {argv[1]}'
        print(f'airpulse {name}: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
