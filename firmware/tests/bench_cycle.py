"""Per-cycle cost of the firmware's portable core (``airpulse bench firmware``).

One 100 Hz cycle = decode one SERVO_CMD (and a host HEARTBEAT every 20
cycles, 5 Hz) + behaviours (watchdog tick, arming rule, HEARTBEAT/RC when
due) + encode one IMU frame. Runs on MicroPython and CPython and measures
process CPU time (``jscpu`` from tests/run_mp.mjs on the VM, ``time.process_time_ns``
on CPython), so other load on the machine does not stretch it. Prints one
line ``BENCH {json}`` with microseconds per cycle (best of ``rounds``) and
per part (the timer calls' own cost subtracted).
"""

import json
import sys
import time

from airpulse_fw import core
from airpulse_fw import protocol as p


def _cpu():
    try:
        import jscpu
        return jscpu.cpu_us
    except ImportError:
        return lambda: time.process_time_ns() // 1000


def _setup(n):
    t = [0]
    fw = core.Firmware(lambda: t[0], neutral_us=(1400, 1600))
    host = p.Encoder()
    hb = [host.heartbeat(True, False, False, i, '', sender=p.SENDER_HOST) for i in range(n // 20 + 1)]
    cmds = [host.servo_cmd(i, True, (1500 + i % 300, 1500 - i % 300)) for i in range(n)]
    return t, fw, hb, cmds


def _cycles(n):
    t, fw, hb, cmds = _setup(n)
    for i in range(n):
        t[0] += 10000
        if i % 20 == 0:
            fw.receive(hb[i // 20])
        fw.receive(cmds[i])
        fw.tick()
        fw.housekeeping()
        fw.send_imu(t[0], (0.125, -0.25, 9.80665), (0.01, -0.02, 0.03), 31.5)
        fw.drain()
    assert fw.armed and fw.watchdog_trips == 0 and fw.servo_cmds == n
    return fw


def main(n=2000, rounds=5):
    cpu = _cpu()
    best = None
    for _ in range(rounds):
        a = cpu()
        _cycles(n)
        us = (cpu() - a) / n
        best = us if best is None or us < best else best
    # parts: timed one by one inside the cycle, minus the cost of a timer call
    a = cpu()
    for _ in range(1000):
        cpu()
    per_call = (cpu() - a) / 1001
    t, fw, hb, cmds = _setup(n)
    dec = beh = enc = 0
    for i in range(n):
        t[0] += 10000
        a = cpu()
        if i % 20 == 0:
            fw.receive(hb[i // 20])
        fw.receive(cmds[i])
        b = cpu()
        fw.tick()
        fw.housekeeping()
        c = cpu()
        fw.send_imu(t[0], (0.125, -0.25, 9.80665), (0.01, -0.02, 0.03), 31.5)
        fw.drain()
        d = cpu()
        dec += b - a
        beh += c - b
        enc += d - c
    print('BENCH ' + json.dumps({
        'impl': sys.implementation.name, 'cycles': n, 'cycle_us': best,
        'decode_us': max(0.0, dec / n - per_call), 'behaviours_us': max(0.0, beh / n - per_call),
        'encode_imu_us': max(0.0, enc / n - per_call), 'timer_call_us': per_call}))


if __name__ == '__main__':
    here = __file__.rsplit('/', 1)[0] if '/' in __file__ else '.'
    sys.path.insert(0, here + '/..')
    main()
