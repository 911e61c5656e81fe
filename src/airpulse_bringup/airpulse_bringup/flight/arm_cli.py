"""``airpulse arm [--off]``: arm or disarm the attitude controller of a running graph by hand.

For a graph started by ``ros2 launch airpulse_bringup flight.launch.py`` (``airpulse sim``/``fly``
arm by themselves): the controller arms only on ``control/arm`` from the graph's flight director
(docs/architecture.md, "Who may arm"), and this command is that director for one request: a node
named ``flight_director`` on the domain of ``ROS_DOMAIN_ID`` (or ``--domain-id``) sends it, waits
for the controller's answer (asking again while the controller refuses for want of fresh
estimates, up to ``--timeout``) and prints it. While an ``airpulse`` flight runs on the domain its
own director holds the name, and the controller trusts neither.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog='airpulse arm', description=__doc__.split('\n\n')[0])
    p.add_argument('--off', action='store_true', help='disarm instead (the board parks the wings)')
    p.add_argument('--domain-id', type=int, default=None, help='ROS domain (default: ROS_DOMAIN_ID)')
    p.add_argument('--timeout', type=float, default=10.0, help='give up after this long [s] (default 10)')
    args = p.parse_args(argv)
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        p.error(f'--domain-id {args.domain_id}: allowed 0..232')
    if not args.timeout > 0:
        p.error(f'--timeout {args.timeout}: must be > 0')

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from airpulse_controller.arm_service import DIRECTOR, ArmClient
    from airpulse_ros.runner import spin

    context = rclpy.Context()
    if args.domain_id is None:
        rclpy.init(context=context)
    else:
        rclpy.init(context=context, domain_id=args.domain_id)
    stop = threading.Event()
    thread = None
    try:
        node = rclpy.create_node(DIRECTOR, context=context)
        arming = ArmClient(node)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        thread = threading.Thread(target=spin, args=(executor, context, stop), daemon=True)
        thread.start()
        deadline = time.monotonic() + args.timeout
        while True:
            left = max(0.1, deadline - time.monotonic())
            ok, message = arming.request(not args.off, timeout=min(2.0, left))
            if ok or time.monotonic() >= deadline:
                break
            time.sleep(0.2)
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=2.0)
        rclpy.try_shutdown(context=context)
    print(f'airpulse arm: {message}', file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1
