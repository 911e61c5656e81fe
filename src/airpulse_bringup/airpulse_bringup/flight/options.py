"""The command-line options of ``airpulse sim`` and ``airpulse fly`` (the flags both share,
``--set NODE.PARAM=VALUE``, ``--speed``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from airpulse_bringup.flight.graph import DISCOVERY_RANGES, NODES


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument('--duration', type=float, default=20.0, help='flight time after arming [s] (20)')
    p.add_argument('--channel', choices=('offset', 'star'), default='offset',
                   help='modulation channel: stroke offset or STAR (offset)')
    p.add_argument('--profile', default=None,
                   help='reference profile of the controller (default: its config, the Fig. 5F pitch steps)')
    p.add_argument('--bag', type=Path, default=None, help='bag directory (default bags/<kind>-<time>)')
    p.add_argument('--no-record', action='store_true', help='do not start the recorder')
    p.add_argument('--no-live', action='store_true',
                   help='do not start the live view (ground_station, a Foxglove WebSocket server)')
    p.add_argument('--live-port', type=int, default=8765,
                   help='port of the live view on 127.0.0.1 (8765; taken: any free port, printed)')
    p.add_argument('--no-report', action='store_true', help='do not write the report')
    p.add_argument('--report-dir', type=Path, default=None, help='report directory (default <bag>/report)')
    p.add_argument('--composed', action='store_true',
                   help='all nodes in one process on the EventsExecutor (default: one process per node)')
    p.add_argument('--no-realtime', action='store_true',
                   help='normal scheduling for the flight nodes (default: SCHED_FIFO, locked memory, '
                        'frozen GC where permitted; README "Real-time scheduling")')
    p.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (default: a random free one)')
    p.add_argument('--discovery-range', choices=DISCOVERY_RANGES, default='LOCALHOST',
                   help='ROS_AUTOMATIC_DISCOVERY_RANGE of the graph: LOCALHOST (this machine only), or '
                        'SUBNET for a graph split across hosts, e.g. the recorder and the live view on a '
                        'ground computer (README "Two hosts"; ROS_STATIC_PEERS passes through)')
    p.add_argument('--params-file', type=Path, action='append', default=[],
                   help='extra params file(s), applied after the defaults')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='override one parameter, e.g. --set star_cpg.servo_rate_hz=200')


def parse_sets(items: list[str]) -> dict[str, dict]:
    import yaml

    out: dict[str, dict] = {}
    for item in items:
        key, sep, value = item.partition('=')
        node, dot, param = key.partition('.')
        if not sep or not dot or node not in NODES:
            raise SystemExit(f'airpulse: --set {item!r}: expected NODE.PARAM=VALUE with NODE one of '
                             + ', '.join(NODES))
        out.setdefault(node, {})[param] = yaml.safe_load(value)
    return out


def _speed(text: str) -> float:
    """``--speed``: a factor in [0.1, 1000] or ``max`` (0.0: as fast as the graph answers)."""
    if text.strip().lower() == 'max':
        return 0.0
    try:
        value = float(text)
    except ValueError:
        value = float('nan')
    if not 0.1 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f'{text!r}: a factor in [0.1, 1000] or max')
    return value


def sim_parser() -> argparse.ArgumentParser:
    """The options of ``airpulse sim`` (also what the latency bench flies with)."""
    p = argparse.ArgumentParser(prog='airpulse sim', description='Fly the simulated AirPulse closed-loop.')
    p.add_argument('--port', default=None,
                   help='use a separately started sim_board at this URL instead of starting one '
                        '(the swap a real board makes: only the port changes)')
    p.add_argument('--speed', type=_speed, default=1.0,
                   help='simulated seconds per wall second, or max: as fast as the graph answers (1)')
    p.add_argument('--reference-from', type=Path, default=None, metavar='LOG',
                   help="fly the pitch reference of a real flight (legacy CSV or bag), released at the "
                        "log's initial attitude; channel and gains by --channel/--set (flight/replay.py)")
    p.add_argument('--relay-floor', action='store_true',
                   help='benchmark floor: the flight nodes replaced by relays that publish fixed messages on '
                        'the same topics, the wings at neutral (airpulse_bringup/benches/relay_floor.py)')
    add_common(p)
    return p


def fly_parser() -> argparse.ArgumentParser:
    """The options of ``airpulse fly``."""
    p = argparse.ArgumentParser(prog='airpulse fly', description='Fly the real AirPulse board.')
    p.add_argument('--port', required=True,
                   help='board link URL: /dev/ttyUSB0, serial:///dev/ttyUSB0:921600, tcp://127.0.0.1:5760')
    p.add_argument('--connect-timeout', type=float, default=10.0,
                   help='seconds to wait for the board heartbeat before refusing to arm (10)')
    add_common(p)
    return p
