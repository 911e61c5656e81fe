"""The ``airpulse`` command: one entry point for every AirPulse tool.

Each sub-command lives in its own module and is imported only when used, so
``airpulse --help`` is fast and a broken optional tool cannot break the others.
Every target is a ``main(argv: list[str]) -> int`` function.
"""

from __future__ import annotations

import importlib
import sys

# name -> (module:function, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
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
    'bench': ('airpulse_bringup.benches.bench:main', 'benchmarks (`airpulse bench list`)'),
}


def usage() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = ['usage: airpulse COMMAND [args...]', '', 'commands:']
    lines += [f'  {n:<{width}}  {h}' for n, (_, h) in COMMANDS.items()]
    lines += ['', "`airpulse COMMAND --help` for a command's options."]
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ('-h', '--help', 'help'):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f'airpulse: unknown command {name!r}\n\n{usage()}', file=sys.stderr)
        return 2
    target, _ = COMMANDS[name]
    module_name, func_name = target.split(':')
    func = getattr(importlib.import_module(module_name), func_name)
    return int(func(rest) or 0)


if __name__ == '__main__':
    sys.exit(main())
