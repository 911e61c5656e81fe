"""Board microsecond clock -> host time, monotonic, with offset and drift estimated.

The board stamps every sample with its own u32 microsecond counter (docs/protocol.md,
section 4). Host arrival times carry the serial/USB/TCP delay, which is always
positive and jittery (samples arrive in bursts of a read). The mapping

    host(b) = b + a + d (b - b_ref)

(offset ``a``, drift ``d``) is fitted to the *lower envelope* of the residuals
``r = arrival - b``: the minimum residual per bin of board time lies closest to
the true offset plus the minimal transport delay. The slope is the least-squares
slope of the bin minima over a sliding window; the intercept then puts the line
under every bin minimum. Consequences:

- stamps are spaced as the board sampled them: read jitter does not appear as
  IMU timing jitter;
- a stamp is not later than the sample's arrival (it was measured before) once
  the estimate has settled; while it settles, corrections are slewed (1 ms/s
  up, 10 ms/s down) rather than stepped, and a stamp is never later than its
  arrival by more than ``late_tolerance_s`` (2 ms);
- stamps never go backwards (a strict monotonic guard remains);
- the u32 counter wrap (every 71.6 min) is unwrapped; a board reboot or any
  jump inconsistent with host time (residual change beyond ``reset_threshold_s``)
  restarts the estimate, keeping the output monotonic.

Nothing here imports ROS: feed integers, get integers.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


@dataclass
class _Bin:
    index: int
    board_ns: int
    r_min: int


class BoardClock:
    """Maps board timestamps [us] onto a host clock [ns] (any clock; the caller's).

    ``stamp(board_us, arrival_ns) -> host_ns`` for each sample, in arrival order.
    Samples of several sensors sharing the board clock may be mixed.
    """

    def __init__(self, wrap_bits: int = 32, bin_s: float = 0.5, window_bins: int = 60,
                 warmup_s: float = 0.5, max_slew: float = 1e-3, max_slew_down: float = 1e-2,
                 max_drift: float = 1e-3, late_tolerance_s: float = 2e-3,
                 reset_threshold_s: float = 1.0) -> None:
        """``bin_s``: length of a board-time bin for the envelope; ``window_bins``: bins fitted;
        ``warmup_s``: board time after a (re)start during which the estimate is applied at once;
        ``max_slew``, ``max_slew_down``: after warm-up, increases / decreases of the applied
        offset are limited to these rates [s/s];
        ``max_drift``: drift estimates are clamped to +-this [s/s];
        ``late_tolerance_s``: a stamp is never later than its arrival by more than this;
        ``reset_threshold_s``: a residual this far from the model means reboot/jump: restart.
        """
        if wrap_bits < 8:
            raise ValueError(f'wrap_bits must be >= 8, got {wrap_bits}')
        self._modulo = 1 << wrap_bits
        self._bin_ns = int(bin_s * 1e9)
        self._bins: deque[_Bin] = deque(maxlen=window_bins)
        self._warmup_ns = int(warmup_s * 1e9)
        self._max_slew = max_slew
        self._max_slew_down = max_slew_down
        self._late_ns = late_tolerance_s * 1e9
        self._max_drift = max_drift
        self._reset_ns = int(reset_threshold_s * 1e9)
        self.resets = 0
        """Estimator restarts after reboots or jumps (the first sample is not counted)."""
        self.samples = 0
        self._last_out: dict[int, int] = {}
        self._restart()

    # ----------------------------------------------------------------- state
    def _restart(self) -> None:
        self._last_raw: int | None = None
        self._board_ns = 0        # unwrapped board time of the last sample [ns]
        self._start_board_ns = 0
        self._bins.clear()
        self._a = 0.0             # fitted intercept at _b_ref [ns]
        self._d = 0.0             # fitted drift [s/s]
        self._b_ref = 0
        self._applied: float | None = None  # applied offset (output - board time) [ns]
        self._last_board_for_slew = 0

    def reset(self) -> None:
        """Forget the estimate (e.g. a new board was connected); output stays monotonic."""
        self._restart()

    @property
    def offset_ns(self) -> float:
        """Current applied offset host - board [ns] (0 before the first sample)."""
        return 0.0 if self._applied is None else self._applied

    @property
    def drift(self) -> float:
        """Estimated rate error of the board clock [s/s], positive when it runs fast (50e-6 = 50 ppm)."""
        return -self._d / (1.0 + self._d)

    @property
    def synced(self) -> bool:
        """True once the warm-up is over (the estimate is slewed, not stepped)."""
        return self._applied is not None and self._board_ns - self._start_board_ns >= self._warmup_ns

    # ----------------------------------------------------------------- model
    def _target(self, board_ns: int) -> float:
        return self._a + self._d * (board_ns - self._b_ref)

    def _fit(self) -> None:
        """Lower-envelope line: the edge of the lower convex hull of the bin minima spanning their mean.

        This is the linear program "maximise the line's mean subject to lying under every minimum"
        (Moon, Skelly & Towsley, "Estimation and removal of clock skew from network delay
        measurements", 1999): robust to the positive, skewed delay and to read-period aliasing.
        """
        bins = self._bins
        b_ref = bins[-1].board_ns
        pts = [((b.board_ns - b_ref) * 1e-9, float(b.r_min)) for b in bins]
        d = 0.0
        if len(pts) >= 2:
            hull: list[tuple[float, float]] = []
            for pt in pts:  # monotone chain, lower hull (x increasing)
                while len(hull) >= 2 and _cross(hull[-2], hull[-1], pt) <= 0.0:
                    hull.pop()
                hull.append(pt)
            x_mean = sum(x for x, _ in pts) / len(pts)
            for (x0, y0), (x1, y1) in zip(hull, hull[1:], strict=False):
                if x1 >= x_mean and x1 > x0:
                    d = (y1 - y0) / (x1 - x0) * 1e-9
                    break
        d = max(-self._max_drift, min(self._max_drift, d))
        self._d = d
        self._b_ref = b_ref
        # intercept: the line lies under every bin minimum (lower envelope)
        self._a = min(b.r_min - d * (b.board_ns - b_ref) for b in bins)

    # ----------------------------------------------------------------- main entry
    def stamp(self, board_us: int, arrival_ns: int, stream: int = 0) -> int:
        """Host time [ns] at which the sample stamped ``board_us`` was taken.

        ``stream`` names a sensor stream (e.g. the message id): stamps never go
        backwards within a stream. Sensors share the board clock, so a sample
        may be older than the newest one seen (a slow sensor sent late); such a
        sample (less than ``reset_threshold_s`` older) is mapped with the
        current estimate without moving it.
        """
        raw = int(board_us) % self._modulo
        arrival_ns = int(arrival_ns)
        self.samples += 1
        newest = True
        board_ns = 0
        if self._last_raw is not None:
            delta = (raw - self._last_raw) % self._modulo
            if delta < self._modulo // 2:
                board_ns = self._board_ns + delta * 1000
            else:
                board_ns = self._board_ns - (self._modulo - delta) * 1000
                newest = False
            if (not newest and self._board_ns - board_ns > self._reset_ns) or \
                    abs(arrival_ns - board_ns - self._target(board_ns)) > self._reset_ns:
                # backwards beyond any reordering (reboot), or a jump inconsistent with host
                # time (reboot near the wrap, a long gap, a host clock step): start again
                self.resets += 1
                self._restart()
        if self._last_raw is None:
            board_ns = 0  # (re)start: board time origin at this sample
            newest = True
        b = board_ns
        r = arrival_ns - b
        if not newest:
            out = b + int(round(min(self.offset_ns, float(r) + self._late_ns)))
            return self._monotonic(stream, out)
        self._board_ns = b
        self._last_raw = raw

        # lower envelope per bin
        idx = b // self._bin_ns
        bins = self._bins
        if not bins or bins[-1].index != idx:
            bins.append(_Bin(idx, b, r))
            self._fit()
        elif r < bins[-1].r_min:
            bins[-1].board_ns = b
            bins[-1].r_min = r
            # keep the slope until the bin closes; the line just moves under the new minimum
            self._a = min(self._a, r - self._d * (b - self._b_ref))

        target = self._target(b)
        if self._applied is None or b - self._start_board_ns < self._warmup_ns:
            applied = min(target, float(r))
        else:
            dt = max(0, b - self._last_board_for_slew)
            # later stamps are slewed slowly; earlier ones (the sample arrived before its model
            # stamp) faster, and never more than late_tolerance after the arrival
            applied = min(max(target, self._applied - self._max_slew_down * dt),
                          self._applied + self._max_slew * dt)
            applied = min(applied, float(r) + self._late_ns)
        self._applied = applied
        self._last_board_for_slew = b
        return self._monotonic(stream, b + int(round(applied)))

    def _monotonic(self, stream: int, out: int) -> int:
        last = self._last_out.get(stream)
        if last is not None and out <= last:
            out = last + 1
        self._last_out[stream] = out
        return out


class SimBoardClock:
    """The board clock IS the host clock: a simulated board under ``use_sim_time``.

    ``sim_board`` with ``publish_clock`` stamps its samples with the physics time
    since boot and publishes that same time as ``/clock`` (docs/simulation.md,
    "Time"), so the mapping is the identity: ``stamp = board time`` [ns], the u32
    microsecond counter unwrapped (absolute, from the first sample). Same
    interface as :class:`BoardClock`; no fit, no slew, no dependence on when a
    sample arrived, so the stamps are exactly the board's sample times.
    """

    offset_ns = 0.0
    drift = 0.0
    synced = True

    def __init__(self, wrap_bits: int = 32) -> None:
        self._modulo = 1 << wrap_bits
        self.resets = 0
        self.samples = 0
        self._last_out: dict[int, int] = {}
        self.reset()

    def reset(self) -> None:
        """A new board (or a reboot): the counter starts again; output stays monotonic per stream."""
        self._wraps = 0
        self._last_raw: int | None = None

    def stamp(self, board_us: int, arrival_ns: int = 0, stream: int = 0) -> int:
        raw = int(board_us) % self._modulo
        self.samples += 1
        last = self._last_raw
        if last is not None and raw < last and last - raw > self._modulo // 2:
            self._wraps += 1                    # the counter wrapped (every 71.6 min)
        if last is None or raw > last or last - raw > self._modulo // 2:
            self._last_raw = raw
        out = (self._wraps * self._modulo + raw) * 1000
        prev = self._last_out.get(stream)
        if prev is not None and out <= prev:
            out = prev + 1                      # never backwards within a stream
        self._last_out[stream] = out
        return out


class SimClockGate:
    """No sample ahead of the node's clock: wait until ``now_ns()`` covers a sample's stamp.

    Under ``use_sim_time`` the node clock comes from ``/clock``, which the
    simulated board publishes before the frames of that time (docs/simulation.md,
    "Time"), but over another path: a sample read from the link may be ready
    before the node has taken the ``/clock`` that covers it. In the composed model
    the downstream nodes then see it ahead of their clocks too (their clocks are
    set by the same callback, ``ComposedGraph.share_sim_clock``), and the
    estimator rejects a sample stamped too far ahead of its clock (its
    ``max_stamp_lead``). :meth:`wait` holds the sample until the clock covers its
    stamp (within ``tolerance_ns``: the board's microsecond stamps against the
    nanosecond ``/clock``), at most ``timeout_s`` of wall time (a ``/clock`` lost:
    best-effort QoS; counted in ``timeouts``). :meth:`notify` is called after each
    clock update (a post-jump callback of the node's clock). ROS-free: the clock
    is a callable.
    """

    def __init__(self, now_ns: Callable[[], int], timeout_s: float = 0.05, tolerance_ns: int = 1000):
        self._now_ns = now_ns
        self.timeout_s = timeout_s
        self.tolerance_ns = tolerance_ns
        self._cond = threading.Condition()
        self.waits = 0        # samples that had to wait for their /clock
        self.timeouts = 0     # ... and were let through after timeout_s without it

    def notify(self) -> None:
        """The clock moved: wake a waiting :meth:`wait`."""
        with self._cond:
            self._cond.notify_all()

    def wait(self, stamp_ns: int) -> bool:
        """Return once the clock covers ``stamp_ns`` (True) or after ``timeout_s`` (False)."""
        due = stamp_ns - self.tolerance_ns
        if self._now_ns() >= due:
            return True
        self.waits += 1
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while self._now_ns() < due:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    self.timeouts += 1
                    return False
                self._cond.wait(remaining)
        return True
