"""``airpulse bag info BAG`` | ``airpulse bag repair BAG``: the bag command."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from airpulse_bringup.recording import reader, repair
from airpulse_bringup.recording.errors import BagError

__all__ = ['format_info', 'main']


def format_info(meta: dict[str, Any], path: str | Path = '') -> str:
    """``ros2 bag info``-style text of a metadata dict."""
    start = meta['starting_time']['nanoseconds_since_epoch']
    duration = meta['duration']['nanoseconds']
    size = sum((Path(path) / f).stat().st_size for f in meta['relative_file_paths']
               if (Path(path) / f).is_file()) if path else 0

    def stamp(ns: int) -> str:
        return time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(ns / 1e9)) + f'.{ns % 1_000_000_000:09d} UTC'
    lines = [
        f'Files:             {", ".join(meta["relative_file_paths"])}',
        f'Bag size:          {size / 1e6:.3f} MB',
        f'Storage id:        {meta["storage_identifier"]} (metadata version {meta["version"]}, '
        f'ros_distro {meta.get("ros_distro", "")})',
        f'Duration:          {duration / 1e9:.3f} s',
        f'Start:             {stamp(start)}',
        f'End:               {stamp(start + duration)}',
        f'Messages:          {meta["message_count"]}',
        'Topic information:',
    ]
    width = max([len(t['topic_metadata']['name']) for t in meta['topics_with_message_count']] + [5])
    for t in meta['topics_with_message_count']:
        md = t['topic_metadata']
        qos = md.get('offered_qos_profiles') or []
        if isinstance(qos, str):
            qos = yaml.safe_load(qos) or []
        rel = ','.join(sorted({q.get('reliability', '?') for q in qos})) or '-'
        pubs = f'{len(qos)} publisher' + ('s' if len(qos) != 1 else '')
        lines.append(f'  {md["name"]:<{width}}  {md["type"]:<34} {t["message_count"]:>9} msgs  '
                     f'{md["serialization_format"]}  qos {rel} ({pubs})')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """``airpulse bag repair BAG`` | ``airpulse bag info BAG``."""
    parser = argparse.ArgumentParser(prog='airpulse bag', description='rosbag2 (MCAP) bag utilities')
    sub = parser.add_subparsers(dest='cmd', required=True)
    p_info = sub.add_parser('info', help='print files, duration, topics and counts')
    p_info.add_argument('bag')
    p_repair = sub.add_parser('repair', help='rebuild summaries and metadata.yaml after a crash')
    p_repair.add_argument('bag')
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    # bad input (BagError, OSError) ends in one line at the `airpulse` dispatcher (flight/cli.py)
    if args.cmd == 'info':
        meta = reader.info(args.bag)
        try:
            text = format_info(meta, args.bag if Path(args.bag).is_dir() else '')
        except (KeyError, TypeError, AttributeError, ValueError) as exc:
            raise BagError(f'{args.bag}: malformed bag information ({type(exc).__name__}: {exc})') from None
        print(text)
    else:
        repair.repair(args.bag)
    return 0


if __name__ == '__main__':
    sys.exit(main())
