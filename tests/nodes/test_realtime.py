"""The ``realtime`` section of the flight nodes, applied by the kernel for real.

Each node is started as its own process, as ``ros2 run`` would. Without the privilege
(the child loses CAP_SYS_NICE and CAP_IPC_LOCK from its capability bounding set and
runs with RLIMIT_RTPRIO 0, through ``setpriv``/``prlimit``) it must run and say so in
exactly one warning; with it (root, as in CI) every thread runs SCHED_FIFO at the
configured priority and the bridge's port reader at its own, higher one. The kernel's
view is read back with ``os.sched_getscheduler``/``sched_getparam`` per thread.
No latency is asserted: that is ``airpulse bench latency``.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

from airpulse_msgs.msg import ServoCommand
from tests.conftest import VENV_BIN

ROOT = os.geteuid() == 0


def wait_for_text(graph, proc, text: str, timeout: float = 20.0) -> str:
    """The node's output once ``text`` appears in it (or the process ended, or ``timeout``)."""
    deadline = time.monotonic() + timeout
    out = graph.output(proc)
    while text not in out and proc.poll() is None and time.monotonic() < deadline:
        graph.spin_for(0.05)   # spins the probe meanwhile (collecting messages)
        out = graph.output(proc)
    return out


def policies(pid: int) -> dict[int, tuple[int, int]]:
    """{tid: (policy, priority)} of every thread of ``pid``."""
    out = {}
    for tid in (int(t) for t in os.listdir(f'/proc/{pid}/task')):
        try:
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
        except OSError:
            pass   # the thread ended meanwhile
    return out


def unprivileged(cmd: list[str]) -> list[str]:
    """``cmd`` without the right to real-time scheduling or locked memory."""
    wrapped = [shutil.which('prlimit') or 'prlimit', '--rtprio=0:0', '--']
    if ROOT:
        wrapped += [shutil.which('setpriv') or 'setpriv', '--inh-caps=-all',
                    '--bounding-set=-sys_nice,-ipc_lock', '--']
    return wrapped + cmd


def test_without_privilege_the_node_runs_and_warns_once(ros_graph):
    if shutil.which('prlimit') is None or (ROOT and shutil.which('setpriv') is None):
        pytest.fail('prlimit/setpriv (util-linux) are needed to drop the privilege')
    cmds = ros_graph.collect('servo/command', ServoCommand)
    cmd = [str(VENV_BIN / 'star_cpg'), '--ros-args', '-p', 'realtime.enabled:=true',
           '-p', 'realtime.priority:=33']
    proc = ros_graph.start_command(unprivileged(cmd), name='star_cpg')
    # parked, the slaved CPG keeps commanding the wings from its timer: it runs
    assert ros_graph.spin_until(lambda: len(cmds) >= 5 or proc.poll() is not None, 30.0), \
        ros_graph.output(proc)
    assert proc.poll() is None, ros_graph.output(proc)
    assert len(cmds) >= 5
    threads = policies(proc.pid)
    assert threads and all(policy == os.SCHED_OTHER for policy, _ in threads.values()), threads
    graph_out = ros_graph.output(proc)
    assert ros_graph.stop(proc) == 0
    lines = [line for line in ros_graph.output(proc).splitlines() if 'realtime:' in line]
    assert len(lines) == 1, lines
    assert 'WARN' in lines[0] and 'SCHED_FIFO priority 33' in lines[0] and 'not permitted' in lines[0]
    assert 'mlockall' in lines[0] and 'running with normal scheduling' in lines[0]
    assert 'realtime:' in graph_out   # said while starting, not at exit


@pytest.mark.skipif(not ROOT, reason='SCHED_FIFO needs root or CAP_SYS_NICE (CI runs as root)')
def test_with_privilege_every_thread_runs_sched_fifo_at_its_priority(ros_graph):
    cmds = ros_graph.collect('servo/command', ServoCommand)
    proc = ros_graph.start('star_cpg', '-p', 'realtime.enabled:=true', '-p', 'realtime.priority:=33')
    out = wait_for_text(ros_graph, proc, 'realtime: SCHED_FIFO priority 33')
    assert 'realtime: SCHED_FIFO priority 33' in out, out
    assert 'memory locked' in out and 'GC frozen' in out
    assert ros_graph.spin_until(lambda: len(cmds) >= 5, 30.0), out
    threads = policies(proc.pid)
    assert threads[proc.pid] == (os.SCHED_FIFO, 33)
    assert all(v == (os.SCHED_FIFO, 33) for v in threads.values()), threads
    status = Path(f'/proc/{proc.pid}/status').read_text()
    locked_kb = int(next(line for line in status.splitlines() if line.startswith('VmLck:')).split()[1])
    assert locked_kb > 0
    assert ros_graph.stop(proc) == 0
    assert 'WARN' not in ''.join(line for line in ros_graph.output(proc).splitlines() if 'realtime' in line)


@pytest.mark.skipif(not ROOT, reason='SCHED_FIFO needs root or CAP_SYS_NICE (CI runs as root)')
def test_bridge_reader_thread_runs_highest(ros_graph):
    proc = ros_graph.start('board_bridge', '-p', 'port:=loop://', '-p', 'realtime.enabled:=true',
                           '-p', 'realtime.priority:=30', '-p', 'realtime.reader_priority:=35',
                           '-p', 'realtime.lock_memory:=false')
    out = wait_for_text(ros_graph, proc, 'realtime: SCHED_FIFO priority 30')
    assert 'realtime: SCHED_FIFO priority 35 on the port reader thread' in out, out
    threads = policies(proc.pid)
    reader = [tid for tid, v in threads.items() if v == (os.SCHED_FIFO, 35)]
    assert len(reader) == 1, threads
    assert all(v == (os.SCHED_FIFO, 30) for tid, v in threads.items() if tid not in reader), threads
    assert ros_graph.stop(proc) == 0


def test_disabled_by_default_for_ros2_run(ros_graph):
    cmds = ros_graph.collect('servo/command', ServoCommand)
    proc = ros_graph.start('star_cpg')
    assert ros_graph.spin_until(lambda: len(cmds) >= 3, 30.0), ros_graph.output(proc)
    assert all(policy == os.SCHED_OTHER for policy, _ in policies(proc.pid).values())
    assert ros_graph.stop(proc) == 0
    assert 'realtime' not in ros_graph.output(proc)


@pytest.mark.parametrize('param, value, allowed', [
    ('realtime.priority', '99', '[1, 98]'),
    ('realtime.cpus', "'0-x'", 'CPU list'),
    ('realtime.gc', 'never', "'freeze', 'python'"),
])
def test_bad_realtime_parameter_refused_at_startup(ros_graph, param, value, allowed):
    proc = ros_graph.start('estimator', '-p', f'{param}:={value}')
    assert proc.wait(timeout=30) == 2
    out = ros_graph.output(proc)
    fatal = [line for line in out.splitlines() if 'FATAL' in line]
    assert len(fatal) == 1 and param in fatal[0] and allowed in fatal[0], out
    assert 'Traceback' not in out
