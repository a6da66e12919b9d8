"""
Start and stop the package's nodes as separate processes, confined to this machine.

One copy of the launching rules for everything that runs nodes without ros2 launch:
the closed-loop main job, ``flmpc-bench ros`` and the integration tests.

Network rule: every child gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the
ROS_DOMAIN_ID asked for; static peers (which could reach other hosts) are removed.
"""

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence

import yaml

PACKAGE = 'flmpc_ros'
STOP_TIMEOUT_S = 5.0
EXECUTABLE_WAIT_S = 10.0  # scripts/env.sh briefly removes lib/flmpc_ros while reinstalling


def ros_environment(domain_id: int, base: Optional[Mapping[str, str]] = None) -> Dict[str, str]:
    """Return a copy of ``base`` (default os.environ) confined to this machine and domain."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(int(domain_id))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_STATIC_PEERS', None)     # static peers could reach other hosts
    env.pop('ROS_LOCALHOST_ONLY', None)   # deprecated; conflicts with the range above
    env['PYTHONUNBUFFERED'] = '1'
    return env


def installed_executable(exe: str, wait_s: float = EXECUTABLE_WAIT_S) -> Path:
    """Return ``<prefix>/lib/flmpc_ros/<exe>``, where ``ros2 run`` finds it."""
    prefix = os.environ.get('VIRTUAL_ENV') or sys.prefix
    path = Path(prefix) / 'lib' / PACKAGE / exe
    deadline = time.monotonic() + wait_s
    while not os.access(path, os.X_OK):
        if time.monotonic() > deadline:
            raise FileNotFoundError(f'{path} not found: re-run `source scripts/env.sh`')
        time.sleep(0.1)
    return path


def param_arg(name: str, value: Any) -> str:
    """Return ``name:=value`` for ``-p``, the value in YAML flow style as ROS reads it."""
    if isinstance(value, float):
        text = _double_text(value)
    else:
        text = yaml.safe_dump(list(value) if isinstance(value, tuple) else value,
                              default_flow_style=True).strip()
        text = text.removesuffix('...').strip()
    return f'{name}:={text}'


def _double_text(value: float) -> str:
    """Return a float as YAML that no parser can take for an int: 1.0, 1.0e-06."""
    text = repr(value)
    mantissa, _, exponent = text.partition('e')
    if mantissa.lstrip('-').isdigit():
        mantissa += '.0'
    return f'{mantissa}e{exponent}' if exponent else mantissa


def node_command(executable: Path, params_file=None, params: Optional[Mapping] = None,
                 namespace: Optional[str] = None, remaps: Iterable[str] = (),
                 args: Sequence[str] = (), ros_args: Sequence[str] = ()) -> List[str]:
    """Build a node's command line: ``exe args --ros-args -r ... --params-file ... -p ...``."""
    command = [str(executable), *args, '--ros-args']
    if namespace:
        command += ['-r', f'__ns:={namespace}']
    for remap in remaps:
        command += ['-r', remap]
    if params_file is not None:
        command += ['--params-file', str(params_file)]
    for name, value in (params or {}).items():
        command += ['-p', param_arg(name, value)]
    return command + list(ros_args)


def die_with_parent():
    """Run in a child before exec: SIGTERM it if the parent dies without cleaning up."""
    try:
        import ctypes
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def exec_child_setup():
    """Run in a child before exec: SIGINT at its default, and ``die_with_parent``."""
    # stop_processes stops a node with SIGINT first. An ignored signal stays ignored
    # through exec, so a parent that ignores SIGINT (a background job of a non-interactive
    # shell, and so everything under it) would give its nodes an interpreter that never
    # sees it, and each stop would wait for the SIGTERM after it. libc's signal(), not
    # Python's: this may run in a child forked from any thread.
    try:
        import ctypes
        ctypes.CDLL('libc.so.6', use_errno=True).signal(signal.SIGINT, 0)  # SIG_DFL
    except (OSError, AttributeError):
        pass
    die_with_parent()


def start_process(command: Sequence[str], domain_id: int,
                  log_path: Optional[Path] = None) -> subprocess.Popen:
    """
    Start ``command`` in its own process group on ``domain_id``, LOCALHOST only.

    Output goes to ``log_path`` (a temporary file if None), kept as ``proc.log_path``.
    """
    if log_path is None:
        handle, name = tempfile.mkstemp(prefix=f'{Path(command[0]).name}-', suffix='.log')
        os.close(handle)
        log_path = Path(name)
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    proc = spawn(list(command), ros_environment(domain_id), log_path)
    proc.log_path = str(log_path)
    return proc


def exec_spawn(command: Sequence[str], env: Mapping[str, str], log_path: Path):
    """Run ``command`` in its own session, output to ``log_path``; return its Popen."""
    with open(log_path, 'wb') as log:
        return subprocess.Popen(list(command), env=dict(env), stdout=log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, preexec_fn=exec_child_setup)


# How start_process starts a process: an exec. The test suite, which starts a node over a
# hundred times, puts its preloaded fork server here (test/integration/support/preloaded.py).
spawn = exec_spawn


def stop_processes(processes: Iterable[subprocess.Popen],
                   timeout: float = STOP_TIMEOUT_S) -> List[int]:
    """Stop each process group (SIGINT, then SIGTERM, then SIGKILL); return exit codes."""
    processes = list(processes)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [proc for proc in processes if proc.poll() is None]
        if not alive:
            break
        for proc in alive:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + timeout
        for proc in alive:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    return [proc.wait() for proc in processes]


def read_log(proc: subprocess.Popen) -> str:
    """Return what a process started by ``start_process`` has printed so far."""
    try:
        return Path(proc.log_path).read_text(errors='replace')
    except (AttributeError, OSError):
        return ''


def cpu_seconds(pid: int) -> float:
    """Return the user + system CPU time a process has used, from /proc."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def rss_bytes(pid: int) -> int:
    """Return a process's resident set size, from /proc."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) * 1024
    return 0


def set_own_fifo_priority(priority: int):
    """Run the calling thread (and threads it starts) at SCHED_FIFO ``priority``; 0: normal."""
    if priority:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    else:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def fifo_allowed(priority: int) -> bool:
    """Return True if ``chrt`` exists and SCHED_FIFO ``priority`` is permitted here."""
    if shutil.which('chrt') is None:
        return False
    try:
        set_own_fifo_priority(priority)
    except (OSError, ValueError):
        return False
    set_own_fifo_priority(0)
    return True
