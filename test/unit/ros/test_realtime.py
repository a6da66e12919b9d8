"""flmpc_ros.ros.realtime: SCHED_FIFO for the calling thread only, and when it is refused."""

import os
import threading

from flmpc_ros.ros import realtime
import pytest


@pytest.mark.parametrize('priority, running, cores, refused', [
    (50, 0, 2, False),   # the first loop on 2 cores: one core stays free
    (50, 1, 2, True),    # a second would leave none
    (50, 2, 4, False),
    (50, 3, 4, True),
    (50, 0, 1, True),    # one core: never
    (0, 0, 8, True),     # not a FIFO priority
    (100, 0, 8, True),
])
def test_a_fifo_loop_needs_a_free_core_beside_the_others(priority, running, cores, refused):
    reason = realtime.fifo_refusal(priority, running, cores)
    assert (reason is not None) == refused
    if refused and 1 <= priority <= 99:
        assert f'{running} SCHED_FIFO thread(s)' in reason and f'{cores} core(s)' in reason


def _fifo_permitted() -> bool:
    try:
        realtime.raise_thread(1)
    except OSError:
        return False
    realtime.lower_thread()
    return True


def _in_thread(function):
    result = {}
    thread = threading.Thread(target=lambda: result.update(value=function()))
    thread.start()
    thread.join()
    return result['value']


@pytest.mark.skipif(not _fifo_permitted(), reason='SCHED_FIFO not permitted here')
def test_only_the_raised_thread_runs_fifo_and_threads_it_starts_do_not():
    def raised_thread():
        realtime.raise_thread(10)
        mine = realtime.thread_policy()
        child = _in_thread(realtime.thread_policy)  # e.g. a thread the middleware starts
        counted = realtime.fifo_loops_running()
        realtime.lower_thread()
        return mine, child, counted

    before = realtime.fifo_loops_running()
    mine, child, counted = _in_thread(raised_thread)
    assert mine == os.SCHED_FIFO
    assert child == os.SCHED_OTHER
    assert realtime.thread_policy() == os.SCHED_OTHER  # this (main) thread never changed
    assert counted == before + 1
    # the caller's own process is left out of the count it is judged by
    assert realtime.fifo_loops_running(exclude_pid=os.getpid()) <= before
