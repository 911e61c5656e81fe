"""The board firmware's portable core under CPython as a board on a pty (no plant, no ROS).

    python firmware_pty_board.py LINK SECONDS IMU_RATE_HZ

Creates a pty pair, links LINK to its slave (the host opens that path as a
serial port), waits for the host's first HEARTBEAT, then runs the core's
loop for SECONDS on the wall clock: IMU at IMU_RATE_HZ (every period that
passed is sent, stamped at its sampling instant, as a FIFO read would),
MAG/BARO 50 Hz, POWER 20 Hz, HEARTBEAT/RC from the core; host frames into
the core. Prints one JSON line with the board's counters at the end.
"""

import json
import os
import select
import sys
import time
import tty

from airpulse_fw import core

G = 9.80665


def main(argv):
    link, seconds, rate = argv[0], float(argv[1]), float(argv[2])
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    os.symlink(os.ttyname(slave), link + '.tmp')
    os.replace(link + '.tmp', link)
    t0 = time.monotonic_ns()

    def clock():
        return (time.monotonic_ns() - t0) // 1000

    fw = core.Firmware(clock, neutral_us=(1400, 1600))
    period = int(round(1e6 / rate))
    pending = b''

    def flush(deadline_us):
        nonlocal pending
        pending += fw.drain()
        while pending:
            try:
                n = os.write(master, pending)
                pending = pending[n:]
            except BlockingIOError:
                if clock() > deadline_us:
                    return
                select.select([], [master], [], 0.001)

    def pump():
        try:
            data = os.read(master, 65536)
        except (BlockingIOError, OSError):
            return
        fw.receive(data)

    # wait for the host: nothing is streamed into a port nobody has opened
    start_deadline = clock() + 60_000_000
    while fw.host_heartbeats == 0:
        select.select([master], [], [], 0.01)
        pump()
        fw.housekeeping()
        fw.drain()
        if clock() > start_deadline:
            print(json.dumps({'error': 'no host HEARTBEAT within 60 s'}))
            return 1
    tx0 = fw.frames_tx               # frames before the host was there were not written
    start = clock()
    end = start + int(seconds * 1e6)
    next_imu = start
    k = 0
    due = {'mag': start, 'baro': start, 'power': start}
    rates = {'mag': 20000, 'baro': 20000, 'power': 50000}
    armed_us = 0
    last = start
    imu_sent = 0
    while True:
        now = min(clock(), end)
        pump()
        fw.tick(now)
        if fw.armed:
            armed_us += now - last
        last = now
        while next_imu < end and next_imu <= now:   # every IMU period that passed (a FIFO read)
            k += 1
            fw.send_imu(next_imu, (0.001 * (k % 100), -0.5, G), (0.01, -0.02, 0.03), 31.0)
            imu_sent += 1
            next_imu += period
        if now >= due['mag']:
            due['mag'] += rates['mag']
            fw.send_mag(now, (2.0e-5, -1.0e-6, -4.4e-5))
        if now >= due['baro']:
            due['baro'] += rates['baro']
            fw.send_baro(now, 101325.0, 24.5)
        if now >= due['power']:
            due['power'] += rates['power']
            fw.send_power(now, 8.2, (0.4, 0.5))
        fw.housekeeping(now)
        flush(now + 50_000)
        if now >= end:
            break
        wait = next_imu - clock()
        if wait > 0:
            select.select([master], [], [], wait * 1e-6)
    flush(clock() + 1_000_000)
    d = fw.decoder
    print(json.dumps({
        'seconds': (clock() - start) * 1e-6, 'imu_sent': imu_sent, 'frames_tx': fw.frames_tx - tx0,
        'unsent_bytes': len(pending), 'frames_rx': fw.frames_rx, 'servo_cmds': fw.servo_cmds,
        'host_heartbeats': fw.host_heartbeats, 'watchdog_trips': fw.watchdog_trips,
        'armed_s': armed_us * 1e-6, 'rejected': d.rejected, 'dropped_sequence': d.dropped_sequence,
        'crc_errors': d.crc_errors, 'framing_errors': d.framing_errors}), flush=True)
    time.sleep(1.0)           # let the host read the tail before the pty goes away
    os.unlink(link)
    os.close(master)
    os.close(slave)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
