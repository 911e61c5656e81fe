"""A node process never outlives the process that started it.

Linux ``prctl(PR_SET_PDEATHSIG)`` (through ctypes, no extra dependency): the kernel sends the
child a signal when its parent ends, by ANY cause, SIGKILL included. ``airpulse sim``/``fly`` start
every node in a session of its own (a Ctrl-C in the terminal must not reach them before the
director has disarmed), so nothing else would end them: set in the forked child before ``exec``
(:func:`preexec_die_with_parent`, race-free) and again by :func:`airpulse_ros.run_node` (the parent
of a node started by ``ros2 launch`` is the launch process). The signal is SIGHUP, which
:func:`airpulse_ros.run_node` handles like Ctrl-C but without the recorder's drain (nobody is left to
stop the flight in order): the CPG stops sending, the board's servo watchdog parks the wings, the
recorder finalises its bag at once (without fsync).

The kernel sends the signal once per exiting THREAD of the dead starter: the orphan passes first
to the starter's threads still alive, so the first signals can arrive while ``os.getppid()`` still
names the starter, tens to hundreds of milliseconds before the last. A repeated SIGHUP therefore
never interrupts the node's finalisation, and the node ends at most :data:`DEATH_GRACE_S` after the
first one whatever its finalisation is doing (a bag not finalised by then keeps every chunk written
before and ``airpulse bag repair`` restores it).
"""

from __future__ import annotations

import ctypes
import os
import signal

PR_SET_PDEATHSIG = 1
PR_GET_PDEATHSIG = 2
DEATH_SIGNAL = signal.SIGHUP
SUPERVISOR_ENV = 'AIRPULSE_SUPERVISOR_PID'   # the pid the node's parent must be
DEATH_GRACE_S = 0.7   # after the parent-death signal a node has this long to close its outputs

try:
    _LIBC = ctypes.CDLL(None, use_errno=True)   # loaded before any fork: the child only calls prctl
    _PRCTL = _LIBC.prctl
except (OSError, AttributeError):   # not Linux
    _PRCTL = None


def die_with_parent(sig: int = DEATH_SIGNAL) -> bool:
    """Ask the kernel for ``sig`` when this process's parent ends; False where unsupported."""
    if _PRCTL is None:
        return False
    return _PRCTL(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0


def parent_death_signal() -> int:
    """The signal set by :func:`die_with_parent` (0: none)."""
    if _PRCTL is None:
        return 0
    sig = ctypes.c_int(0)
    return sig.value if _PRCTL(PR_GET_PDEATHSIG, ctypes.byref(sig), 0, 0, 0) == 0 else 0


def supervisor_gone() -> bool:
    """True if this process was started by a supervisor (``AIRPULSE_SUPERVISOR_PID``) that is no
    longer its parent: the supervisor died before :func:`die_with_parent` took effect."""
    pid = os.environ.get(SUPERVISOR_ENV)
    return bool(pid) and pid.isdigit() and os.getppid() != int(pid)


def preexec_die_with_parent() -> None:
    """``subprocess.Popen(preexec_fn=...)``: set the parent-death signal in the child before exec."""
    die_with_parent(DEATH_SIGNAL)
    if supervisor_gone():
        os.kill(os.getpid(), DEATH_SIGNAL)
