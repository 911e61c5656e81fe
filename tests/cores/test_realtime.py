"""airpulse_ros.realtime without ROS: the CPU list, the composed model's merge, the GC control.

What changes the process (GC freeze, scheduling) runs in a child interpreter, never in the
test process itself.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from airpulse_ros.realtime import RealtimeSettings, composed_settings, cpus_problem, parse_cpus


def test_parse_cpus():
    assert parse_cpus('') == ()
    assert parse_cpus('1') == (1,)
    assert parse_cpus('0-2,5') == (0, 1, 2, 5)
    assert parse_cpus(' 3 , 1 ') == (1, 3)
    for bad in ('x', '1-', '2-1', '-1', ',', '1;2'):
        with pytest.raises(ValueError):
            parse_cpus(bad)


def test_cpus_problem_names_the_cpus_of_this_process():
    assert cpus_problem('') is None
    mine = sorted(os.sched_getaffinity(0))
    assert cpus_problem(str(mine[0])) is None
    problem = cpus_problem(str(max(mine) + 1))
    assert problem is not None and ','.join(map(str, mine)) in problem
    assert cpus_problem('0-x') is not None


def test_composed_takes_the_highest_priority_and_any_request():
    off = RealtimeSettings(enabled=False, priority=90)
    a = RealtimeSettings(enabled=True, priority=43, cpus=(1,), lock_memory=False, gc='python', gc_period=2.0)
    b = RealtimeSettings(enabled=True, priority=46, cpus=(0,), lock_memory=True, gc='freeze', gc_period=1.0)
    assert composed_settings([off]) is None
    merged = composed_settings([off, a, b])
    assert merged.priority == 46          # a disabled section does not count
    assert merged.cpus == (0, 1) and merged.lock_memory and merged.gc == 'freeze'
    assert merged.gc_period == 1.0
    assert composed_settings([a, RealtimeSettings(enabled=True)]).cpus == ()   # one allows any CPU


def test_gc_frozen_after_start_up_and_collected_only_at_the_known_point():
    code = textwrap.dedent('''
        import gc, time
        from airpulse_ros import realtime
        from airpulse_ros.realtime import Realtime, RealtimeSettings
        said = []
        rt = Realtime(RealtimeSettings(enabled=True, priority=10, lock_memory=False, gc='freeze',
                                       gc_period=1.0), said.append, said.append)
        rt.apply_thread(tid=0, process_wide=True)   # refused or not, the GC part is applied
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        class Cycle:
            pass
        before = [s['collections'] for s in gc.get_stats()]
        for _ in range(50000):                 # would trigger many automatic collections
            c = Cycle(); c.me = c
        del c
        assert [s['collections'] for s in gc.get_stats()] == before
        realtime._last_collect = time.monotonic()
        rt.collect()                           # within the period of the last one: nothing
        assert [s['collections'] for s in gc.get_stats()] == before and gc.get_count()[0] >= 50000
        keep = [Cycle() for _ in range(1000)]   # alive across the collection
        frozen = gc.get_freeze_count()
        realtime._last_collect -= 1.0
        rt.collect()                           # the period is over: one full collection
        assert gc.get_stats()[2]['collections'] == before[2] + 1 and gc.get_count()[0] < 1000
        assert gc.get_stats()[2]['collected'] >= 50000
        # its survivors are frozen too: the next collection scans only what is new since
        assert gc.get_freeze_count() >= frozen + len(keep)
        print('ok', said)
    ''')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith('ok')
