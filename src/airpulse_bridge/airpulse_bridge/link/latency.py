"""IMU-in -> SERVO_CMD-out latency of the host, matched per IMU sample (ROS-free).

``board_bridge`` keeps the monotonic arrival time of each IMU frame under the stamp it published
for it (:meth:`LatencyTracker.imu_in`); a ServoCommand whose ``source_stamp`` equals such a stamp
closes the sample (:meth:`LatencyTracker.command_sent`, the first command per IMU sample):
``imu_stamp_ns,arrival_ns,sent_ns`` is recorded, and appended as CSV to the latency log when one is
open, with a fourth column ``armed`` (1 or 0: the command's ``armed``, so a reader can tell the
flight from the disarmed start-up and end). IMU frames that arrived before the matched one and never
got a command of their own were overtaken: counted in :attr:`LatencyTracker.superseded` and logged
with ``sent_ns`` = -1 (and the ``armed`` of the command that overtook them).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict, deque

import numpy as np

IMU_ARRIVALS_KEPT = 8192  # IMU stamps remembered for latency matching (8 s at 1 kHz)


class LatencyTracker:
    """Arrivals of IMU samples matched to the commands that reflect them (module docstring).

    :meth:`imu_in` (the link thread) and :meth:`command_sent` (the executor) may run at once.
    """

    def __init__(self, log_path: str = '', kept: int = IMU_ARRIVALS_KEPT):
        self.kept = kept
        self._lock = threading.Lock()
        self._arrivals: OrderedDict[int, int] = OrderedDict()   # stamp -> arrival, in arrival order
        self.records: deque[tuple[int, int, int]] = deque(maxlen=100_000)
        self.superseded = 0  # IMU frames overtaken by a later one before any SERVO_CMD reflected them
        self._latency_ns: deque[int] = deque(maxlen=10_000)
        self._file = open(log_path, 'a', encoding='ascii') if log_path else None  # noqa: SIM115

    def imu_in(self, stamp_ns: int, arrival_ns: int) -> None:
        """An IMU sample published under ``stamp_ns``, its frame read at ``arrival_ns`` (monotonic)."""
        with self._lock:
            arr = self._arrivals
            arr[stamp_ns] = arrival_ns
            if len(arr) > self.kept:
                arr.popitem(last=False)

    def waiting(self, stamp_ns: int) -> bool:
        """The sample stamped ``stamp_ns`` is remembered and no command has matched it yet."""
        with self._lock:
            return stamp_ns in self._arrivals

    def command_sent(self, source_stamp_ns: int, sent_ns: int, armed: bool = True) -> bool:
        """A SERVO_CMD (``armed`` or not) sent at ``sent_ns`` for the sample stamped
        ``source_stamp_ns``; True if it is the first for a remembered sample (recorded)."""
        superseded = []
        arrival = None
        with self._lock:
            arr = self._arrivals
            if source_stamp_ns in arr:
                # frames that arrived before this one and never produced a SERVO_CMD: lost
                while arrival is None:
                    old_key, old_arrival = arr.popitem(last=False)
                    if old_key == source_stamp_ns:
                        arrival = old_arrival
                    else:
                        superseded.append((old_key, old_arrival))
        if arrival is None:
            return False
        self.superseded += len(superseded)
        self.records.append((source_stamp_ns, arrival, sent_ns))
        self._latency_ns.append(sent_ns - arrival)
        if self._file is not None:
            a = 1 if armed else 0
            for old_key, old_arrival in superseded:
                self._file.write(f'{old_key},{old_arrival},-1,{a}\n')
            self._file.write(f'{source_stamp_ns},{arrival},{sent_ns},{a}\n')
        return True

    def percentiles(self) -> tuple[float, float, int]:
        """(p50, p99) of IMU arrival -> SERVO_CMD sent [s] over the recent samples, and their count."""
        if not self._latency_ns:
            return math.nan, math.nan, 0
        lat = np.fromiter(self._latency_ns, dtype=np.int64)
        p50, p99 = np.percentile(lat, [50, 99]) / 1e9
        return float(p50), float(p99), len(lat)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        """Flush and close the log (idempotent)."""
        if self._file is not None:
            self._file.flush()
            self._file.close()
            self._file = None
