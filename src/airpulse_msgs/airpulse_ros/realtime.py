"""Real-time scheduling of the flight chain: SCHED_FIFO, CPU affinity, locked memory, GC control.

What the ROS 2 real-time guidance asks of a control process (docs/README "Real-time
scheduling"), applied from a ``realtime`` parameter section of each flight node
(``board_bridge``, ``estimator``, ``attitude_controller``, ``star_cpg``; not the
recorder or the ground station):

- ``realtime.priority``: the SCHED_FIFO priority of the node's threads (the executor
  and the middleware's receive threads). The bridge's port reader thread gets its own,
  higher ``realtime.reader_priority``: it stamps each IMU frame's arrival.
- ``realtime.cpus``: optional CPU affinity (a list such as ``1`` or ``0-1,3``).
- ``realtime.lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` so no page of the
  process is paged out under it.
- ``realtime.gc``: ``freeze`` collects once after start-up, moves every object alive
  then out of the collector's sight (:func:`gc.freeze`) and disables automatic
  collection, so no collection runs inside a message callback; the young garbage is
  collected at a known point instead, every ``realtime.gc_period`` seconds from a
  timer callback of its own (:meth:`Realtime.collect`), and what survives it is frozen
  too, so each collection scans only the objects made since the previous one (a cycle
  among frozen objects is never collected: the flight chain makes none per message).
  ``python`` leaves Python's collector as it is.

Where the process may not (no CAP_SYS_NICE and an rtprio limit of 0, no CAP_IPC_LOCK
and a small memlock limit) it says so once per process, naming what it could not do,
and runs with normal scheduling.

ROS-free: the node only declares the section (:func:`declare_realtime`) and the
runner or the composed graph calls :meth:`Realtime.apply_process` /
:meth:`Realtime.apply_thread`.
"""

from __future__ import annotations

import ctypes
import errno
import gc
import inspect
import os
import resource
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

PRIORITY_RANGE = (1, 98)   # SCHED_FIFO 99 is the kernel's (watchdog, migration threads)
GC_MODES = ('freeze', 'python')
MCL_CURRENT, MCL_FUTURE = 1, 2
GRANT_HINT = 'grant rtprio as the README says ("Real-time scheduling")'


def parse_cpus(value: str) -> tuple[int, ...]:
    """``'0-1,3'`` -> ``(0, 1, 3)``; ``''`` -> ``()`` (any CPU). ValueError on bad syntax."""
    cpus: set[int] = set()
    for part in (p.strip() for p in value.split(',')):
        if not part:
            continue
        low, dash, high = part.partition('-')
        if not low.isdigit() or (dash and not high.isdigit()):
            raise ValueError(part)
        lo, hi = int(low), int(high) if dash else int(low)
        if hi < lo:
            raise ValueError(part)
        cpus.update(range(lo, hi + 1))
    if value.strip() and not cpus:
        raise ValueError(value)
    return tuple(sorted(cpus))


def cpus_problem(value: str) -> str | None:
    """Validator of ``realtime.cpus``: None if fine, else the allowed range in words."""
    available = sorted(os.sched_getaffinity(0))
    allowed = (f"'' (any CPU) or a CPU list such as '1' or '0-1,3' of the CPUs this process may use "
               f"({','.join(map(str, available))})")
    try:
        cpus = parse_cpus(value)
    except ValueError:
        return allowed
    if any(c not in available for c in cpus):
        return allowed
    return None


@dataclass(frozen=True)
class RealtimeSettings:
    """One node's ``realtime`` section (see the module docstring)."""

    enabled: bool = False
    priority: int = 40
    reader_priority: int | None = None   # the bridge's port reader thread only
    cpus: tuple[int, ...] = ()
    lock_memory: bool = True
    gc: str = 'freeze'
    gc_period: float = 1.0


def realtime_params(priority: int, reader_priority: int | None = None) -> list:
    """The ``realtime`` section as :class:`airpulse_ros.params.Param` (node defaults: off)."""
    from airpulse_ros.params import Param

    lo, hi = PRIORITY_RANGE
    params = [
        Param('realtime.enabled', False, 'run this node under SCHED_FIFO with locked memory and GC control '
              '(airpulse sim/fly: on unless --no-realtime)', read_only=True),
        Param('realtime.priority', priority, 'SCHED_FIFO priority of the executor and middleware threads',
              low=lo, high=hi, read_only=True),
        Param('realtime.cpus', '', "CPU affinity, e.g. '1' or '0-1' ('' : any CPU)", read_only=True,
              validate=cpus_problem),
        Param('realtime.lock_memory', True, 'mlockall(MCL_CURRENT | MCL_FUTURE)', read_only=True),
        Param('realtime.gc', 'freeze', 'freeze: collect and freeze after start-up, no automatic collection; '
              'python: the interpreter default', choices=GC_MODES, read_only=True),
        Param('realtime.gc_period', 1.0, 'freeze: period [s] of the collection at a known point (a timer)',
              low=0.05, high=60.0, read_only=True),
    ]
    if reader_priority is not None:
        params.insert(2, Param('realtime.reader_priority', reader_priority,
                               'SCHED_FIFO priority of the port reader thread (the highest of the chain)',
                               low=lo, high=hi, read_only=True))
    return params


def settings_from(values: dict) -> RealtimeSettings:
    """Settings from the declared values (keys ``realtime.*``)."""
    return RealtimeSettings(
        enabled=bool(values['realtime.enabled']), priority=int(values['realtime.priority']),
        reader_priority=(int(values['realtime.reader_priority'])
                         if 'realtime.reader_priority' in values else None),
        cpus=parse_cpus(values['realtime.cpus']), lock_memory=bool(values['realtime.lock_memory']),
        gc=values['realtime.gc'], gc_period=float(values['realtime.gc_period']))


# ---------------------------------------------------------------------------------------- process
_state_lock = threading.Lock()
_warned = False            # the one "may not" warning of this process has been given
_memory_locked = False
_gc_frozen = False
_last_collect = 0.0


def _libc():
    return ctypes.CDLL(None, use_errno=True)


def thread_ids() -> list[int]:
    """Native ids of this process's threads."""
    return sorted(int(t) for t in os.listdir('/proc/self/task'))


def _why(exc: OSError) -> str:
    if exc.errno == errno.EPERM:
        soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        return f'not permitted (no CAP_SYS_NICE, RLIMIT_RTPRIO {soft})'
    return os.strerror(exc.errno or 0) or str(exc)


def set_fifo(tid: int, priority: int) -> None:
    """SCHED_FIFO ``priority`` for the thread ``tid`` (0: the calling thread). OSError if refused."""
    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))


def fifo_priority(tid: int) -> int:
    """The real-time priority of thread ``tid``; 0 under normal scheduling (or if it ended)."""
    try:
        if os.sched_getscheduler(tid) in (os.SCHED_FIFO, os.SCHED_RR):
            return os.sched_getparam(tid).sched_priority
    except OSError:
        pass
    return 0


def lock_memory() -> str | None:
    """mlockall(MCL_CURRENT | MCL_FUTURE) once per process; None, or why it failed."""
    global _memory_locked
    if _memory_locked:
        return None
    if _libc().mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        if err in (errno.EPERM, errno.ENOMEM):
            soft = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
            limit = 'unlimited' if soft == resource.RLIM_INFINITY else f'{soft // 1024} KiB'
            return f'mlockall: not permitted (no CAP_IPC_LOCK, RLIMIT_MEMLOCK {limit})'
        return f'mlockall: {os.strerror(err)}'
    _memory_locked = True
    return None


def freeze_gc() -> None:
    """Collect now, freeze the survivors, and stop automatic collection (once per process)."""
    global _gc_frozen, _last_collect
    if _gc_frozen:
        return
    gc.collect()
    gc.freeze()
    gc.disable()
    _gc_frozen = True
    _last_collect = time.monotonic()


class Realtime:
    """One node's real-time settings and their application to this process.

    ``info``/``warn`` are the node's logger methods. Every refusal of the kernel ends up
    in a single warning per process (:meth:`apply_process`, :meth:`apply_thread`).
    """

    def __init__(self, settings: RealtimeSettings, info: Callable[[str], None],
                 warn: Callable[[str], None]):
        self.settings = settings
        self._info = info
        self._warn = warn
        self.applied = False   # SCHED_FIFO in force for this node's threads

    def _warn_once(self, problems: list[str]) -> None:
        global _warned
        with _state_lock:
            if _warned:
                return
            _warned = True
        self._warn('realtime: ' + '; '.join(problems) + f': running with normal scheduling ({GRANT_HINT})')

    def apply_process(self) -> bool:
        """The process model: every thread of this process not already real-time (and so every
        thread it starts later, which inherits the policy) at ``priority``; memory, affinity and
        GC as configured. Returns whether SCHED_FIFO is in force."""
        s = self.settings
        if not s.enabled:
            return False
        return self._apply(thread_ids(), s.priority, s.cpus, process_wide=True)

    def apply_thread(self, priority: int | None = None, tid: int = 0, process_wide: bool = False,
                     label: str = 'thread') -> bool:
        """One thread (``tid``, 0: the caller) at ``priority`` (default: the section's) and the
        section's CPUs; with ``process_wide`` also the memory and GC settings (the composed
        model's executor thread). Returns whether SCHED_FIFO is in force."""
        s = self.settings
        if not s.enabled:
            return False
        return self._apply([tid or threading.get_native_id()], s.priority if priority is None else priority,
                           s.cpus, process_wide, label)

    def _apply(self, tids: list[int], priority: int, cpus: tuple[int, ...], process_wide: bool,
               label: str = 'thread') -> bool:
        s = self.settings
        problems: list[str] = []
        done: list[str] = []
        if s.lock_memory and process_wide:
            problem = lock_memory()
            if problem:
                problems.append(problem)
            else:
                done.append('memory locked')
        if cpus:
            try:
                for tid in tids:
                    os.sched_setaffinity(tid, cpus)
                done.append('CPUs ' + ','.join(map(str, cpus)))
            except OSError as exc:
                problems.append(f'CPU affinity {list(cpus)}: {exc.strerror}')
        count = 0
        try:
            for tid in tids:
                if fifo_priority(tid) > priority:
                    continue   # a thread given its own, higher priority (the bridge's reader)
                try:
                    set_fifo(tid, priority)
                    count += 1
                except ProcessLookupError:
                    pass   # the thread ended meanwhile
        except OSError as exc:
            problems.append(f'SCHED_FIFO priority {priority}: {_why(exc)}')
        if s.gc == 'freeze' and process_wide:
            freeze_gc()
            done.append(f'GC frozen (a collection of what is new every {s.gc_period:g} s from a timer)')
        if problems:
            self._warn_once(problems)
        if count:
            self.applied = True
            what = f'{count} threads' if len(tids) > 1 else f'{label} {tids[0]}'
            self._info(f'realtime: SCHED_FIFO priority {priority} on {what}'
                       + ''.join(', ' + d for d in done))
        return count > 0

    def collect(self) -> None:
        """The collection at a known point (the node's GC timer), once per ``gc_period``
        in the process however many nodes share it; nothing while the GC is not frozen."""
        global _last_collect
        if not _gc_frozen:
            return
        now = time.monotonic()
        if now - _last_collect < 0.9 * self.settings.gc_period:
            return
        _last_collect = now
        gc.collect()
        # the survivors join the frozen start-up objects: the next collection scans only what is
        # new since this one (a full collection rescanning every survivor of the flight took
        # 1.5-3 ms per second in the composed host at 1 kHz, a stall the chain queues behind)
        gc.freeze()


def timer_callback(callback: Callable[[], None]) -> Callable[[], None]:
    """``callback`` (a bound method) as rclpy's EventsExecutor calls a timer cheaply.

    At every tick the executor asks ``inspect.signature(callback)`` whether it wants a
    ``TimerInfo``; for a bound method that means the function's signature and then a copy
    without ``self`` (about 7 us per tick on the development VM). A plain function carrying
    a ready ``__signature__`` (no parameters) is answered at once.
    """
    def tick() -> None:
        callback()

    tick.__signature__ = inspect.Signature()
    tick.__name__ = getattr(callback, '__name__', 'tick')
    return tick


def declare_realtime(node, priority: int, reader_priority: int | None = None) -> Realtime:
    """Declare the ``realtime`` section on ``node`` (range-checked as every parameter) and
    return its :class:`Realtime`; with ``gc: freeze`` the node gets the collection timer."""
    from airpulse_ros.params import declare_parameters

    values = declare_parameters(node, realtime_params(priority, reader_priority))
    logger = node.get_logger()
    rt = Realtime(settings_from(values), logger.info, logger.warning)
    if rt.settings.enabled and rt.settings.gc == 'freeze':
        node.create_timer(rt.settings.gc_period, timer_callback(rt.collect))
    return rt


def composed_settings(sections: Iterable[RealtimeSettings]) -> RealtimeSettings | None:
    """The composed model runs the flight nodes on one executor thread: it takes the highest
    priority of the enabled sections, the union of their CPUs, and locks memory or freezes
    the GC if any asks. None if no section is enabled."""
    on = [s for s in sections if s.enabled]
    if not on:
        return None
    cpus = tuple(sorted({c for s in on for c in s.cpus})) if all(s.cpus for s in on) else ()
    return RealtimeSettings(enabled=True, priority=max(s.priority for s in on), cpus=cpus,
                            lock_memory=any(s.lock_memory for s in on),
                            gc='freeze' if any(s.gc == 'freeze' for s in on) else 'python',
                            gc_period=min(s.gc_period for s in on))
