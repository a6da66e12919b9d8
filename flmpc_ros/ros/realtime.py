"""
SCHED_FIFO for one thread: the control loop's, never the middleware's.

A process started under ``chrt -f P`` runs every thread at FIFO priority P: Fast DDS's
receive, event and discovery threads too. Several such processes on a machine with
few cores starve everything else (each middleware thread spins or wakes at FIFO
priority), the machine stops answering, and SIGINT is not served. So the controller
raises only its own executor thread (``raise_thread``, on ``threading.get_native_id``),
after its middleware threads exist, and with ``SCHED_RESET_ON_FORK`` so that a thread
the middleware starts later from it stays on the normal scheduler.

One FIFO loop per core would leave no core for the middleware threads the loops wait
on, so a thread is raised only while fewer FIFO loops than cores - 1 run on this host
(``fifo_loops_running`` counts the user-space SCHED_FIFO threads); otherwise the request
is refused with the reason, and the loop runs on the normal scheduler.
"""

import os
from pathlib import Path
import threading
from typing import Optional

SCHED_FIFO_POLICY = 1      # /proc/<pid>/task/<tid>/stat field 41: the policy
KERNEL_THREAD_FLAG = 0x00200000  # PF_KTHREAD in field 9, the task's flags
MAX_PRIORITY = 99


def _stat_fields(path: Path) -> Optional[list]:
    """Return a /proc stat file's fields after the command name (field 3 first), or None."""
    try:
        return path.read_text().rsplit(')', 1)[1].split()
    except (OSError, IndexError):
        return None


def fifo_loops_running(exclude_pid: Optional[int] = None) -> int:
    """
    Return how many user-space threads on this host run under SCHED_FIFO.

    Kernel threads (migration, watchdog) are not counted; nor are the threads of
    ``exclude_pid`` (the caller's own process, when it asks before raising itself).
    """
    count = 0
    for task in Path('/proc').glob('[0-9]*/task/[0-9]*'):
        if exclude_pid is not None and task.parent.parent.name == str(exclude_pid):
            continue
        fields = _stat_fields(task / 'stat')
        # fields[0] is field 3 (the state): field N is fields[N - 3]
        if fields is None or len(fields) < 39:
            continue
        if int(fields[6]) & KERNEL_THREAD_FLAG:
            continue
        if int(fields[38]) == SCHED_FIFO_POLICY:
            count += 1
    return count


def fifo_threads(pid: int) -> int:
    """Return how many threads of process ``pid`` run under SCHED_FIFO."""
    count = 0
    for task in Path(f'/proc/{pid}/task').glob('[0-9]*'):
        fields = _stat_fields(task / 'stat')
        if fields is not None and len(fields) >= 39 and \
                int(fields[38]) == SCHED_FIFO_POLICY:
            count += 1
    return count


def usable_cores() -> int:
    """Return how many cores this process may run on."""
    return len(os.sched_getaffinity(0))


def fifo_refusal(priority: int, running: int, cores: int) -> Optional[str]:
    """Return why a FIFO loop at ``priority`` may not start beside ``running`` ones, or None."""
    if not 1 <= int(priority) <= MAX_PRIORITY:
        return f'SCHED_FIFO priority must be in [1, {MAX_PRIORITY}], got {priority!r}'
    if running + 1 > cores - 1:
        return (f'{running} SCHED_FIFO thread(s) already run on this host of {cores} core(s): '
                'one more would leave no core free for the middleware threads the loops '
                'wait on (at most cores - 1 FIFO loops)')
    return None


def raise_thread(priority: int, thread_id: Optional[int] = None) -> None:
    """
    Put one thread (default: the calling one) under SCHED_FIFO ``priority``.

    Threads it creates afterwards start on the normal scheduler (SCHED_RESET_ON_FORK).
    Raises OSError when not permitted (no CAP_SYS_NICE, no rtprio limit).
    """
    tid = threading.get_native_id() if thread_id is None else thread_id
    os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK,
                          os.sched_param(int(priority)))


def lower_thread(thread_id: Optional[int] = None) -> None:
    """Put one thread (default: the calling one) back on the normal scheduler."""
    tid = threading.get_native_id() if thread_id is None else thread_id
    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


def thread_policy(thread_id: Optional[int] = None) -> int:
    """Return a thread's scheduling policy, without the reset-on-fork flag."""
    tid = threading.get_native_id() if thread_id is None else thread_id
    return os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK


def fifo_permitted(priority: int) -> bool:
    """Say whether this process may put a thread under SCHED_FIFO ``priority``."""
    def attempt(result):
        try:
            raise_thread(priority)
        except (OSError, ValueError):
            return
        result.append(True)
    result = []
    thread = threading.Thread(target=attempt, args=(result,))  # dies with its policy
    thread.start()
    thread.join()
    return bool(result)


def request_fifo(priority: int) -> Optional[str]:
    """
    Raise the calling thread to SCHED_FIFO ``priority`` if the host has a core to spare.

    Return None when raised, else the reason it was not (the thread stays as it was).
    """
    refusal = fifo_refusal(priority, fifo_loops_running(exclude_pid=os.getpid()),
                           usable_cores())
    if refusal is not None:
        return refusal
    try:
        raise_thread(priority)
    except OSError as error:
        return f'SCHED_FIFO {priority} not permitted here ({error}: needs CAP_SYS_NICE or ' \
            'an rtprio limit)'
    return None


def set_loop_thread_priority(priority: int, logger) -> None:
    """Put the calling thread (a node's loop) under SCHED_FIFO ``priority``, 0: back; log it."""
    if not priority:
        if thread_policy() == os.SCHED_FIFO:
            lower_thread()
            logger.info('control loop thread back on the normal scheduler')
        return
    refusal = request_fifo(priority)
    if refusal is None:
        logger.info(f'control loop thread at SCHED_FIFO {priority}; the middleware threads '
                    'stay on the normal scheduler')
    else:
        logger.error(f'SCHED_FIFO {priority} refused, running on the normal scheduler: '
                     f'{refusal}')
