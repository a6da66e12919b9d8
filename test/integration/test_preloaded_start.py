"""
The suite's preloaded fork server (support/preloaded.py) against a plain exec.

Every node the integration tests start comes from it, so it must give a script what an exec
gives it: the exit code (sys.exit, an exception, a signal, an uncaught KeyboardInterrupt),
argv, cwd, environment, sys.path[0], stdin, its own session, non-daemon threads joined and
atexit run before the end; and it must fall back to an exec where it cannot.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

from flmpc_ros.ros import processes
import pytest
from support import preloaded

REPORT = textwrap.dedent("""\
    import atexit, json, os, sys, threading, time
    mode = sys.argv[1]
    report = {'argv': sys.argv[1:], 'cwd': os.getcwd(), 'path0': sys.path[0],
              'domain': os.environ.get('ROS_DOMAIN_ID'),
              'pgid_is_pid': os.getpgid(0) == os.getpid(),
              'stdin': os.path.realpath(f'/proc/self/fd/0'), 'name': __name__,
              'rclpy_loaded': 'rclpy' in sys.modules, 'threads': threading.active_count()}
    print(json.dumps(report), flush=True)
    atexit.register(lambda: print('atexit ran', flush=True))
    if mode == 'exit3':
        sys.exit(3)
    if mode == 'raise':
        raise RuntimeError('boom')
    if mode == 'interrupt':
        raise KeyboardInterrupt
    if mode == 'thread':
        def late():
            time.sleep(0.5)
            print('thread done', flush=True)
        threading.Thread(target=late).start()
        sys.exit(0)
    if mode == 'wait':
        while True:
            time.sleep(0.05)
    """)


@pytest.fixture(name='script')
def script_fixture(tmp_path):
    path = tmp_path / 'bin' / 'report'
    path.parent.mkdir()
    path.write_text(f'#!{sys.executable}\n' + REPORT)
    path.chmod(0o755)
    return path


def run_both(script, mode, tmp_path, env=None, signal_after=None):
    """Run ``script mode`` by exec and through the server; return both (code, log)."""
    env = processes.ros_environment(131, env)
    results = []
    for how, spawn in (('exec', processes.exec_spawn), ('fork', preloaded.spawn)):
        log = tmp_path / f'{how}-{mode}.log'
        proc = spawn([str(script), mode], env, log)
        if signal_after is not None:
            deadline = time.monotonic() + 30.0
            while not log.read_text() and time.monotonic() < deadline:
                time.sleep(0.02)
            os.killpg(proc.pid, signal_after)
        code = proc.wait(timeout=30.0)
        results.append((how, type(proc).__name__, code, log.read_text()))
    return results


def first_report(log: str) -> dict:
    return json.loads(log.splitlines()[0])


def test_a_forked_script_sees_what_an_exec_gives_it(script, tmp_path):
    (exec_how, _, exec_code, exec_log), (_, kind, fork_code, fork_log) = \
        run_both(script, 'exit3', tmp_path)
    assert kind == 'PreloadedProcess', preloaded._server and preloaded._server.broken
    assert exec_code == fork_code == 3
    expected, got = first_report(exec_log), first_report(fork_log)
    assert got == expected | {'threads': got['threads']}, (expected, got)
    assert got['argv'] == ['exit3'] and got['domain'] == '131' and got['pgid_is_pid']
    assert got['stdin'] == '/dev/null' and got['name'] == '__main__'
    assert got['path0'] == str(script.parent) and not got['rclpy_loaded']
    assert got['threads'] == 1       # the server's threads did not come along
    assert exec_log.endswith('atexit ran\n') and fork_log.endswith('atexit ran\n')


@pytest.mark.parametrize('mode, code, text', [
    ('raise', 1, 'RuntimeError: boom'),
    ('interrupt', -signal.SIGINT, 'KeyboardInterrupt'),
    ('thread', 0, 'thread done'),
])
def test_the_ends_of_a_script_are_the_same_either_way(script, tmp_path, mode, code, text):
    (_, _, exec_code, exec_log), (_, kind, fork_code, fork_log) = \
        run_both(script, mode, tmp_path)
    assert kind == 'PreloadedProcess'
    assert exec_code == fork_code == code, (exec_log, fork_log)
    assert text in exec_log and text in fork_log, (exec_log, fork_log)
    if mode == 'thread':   # the non-daemon thread ends before atexit, as the interpreter does
        assert fork_log.index('thread done') < fork_log.index('atexit ran')


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGKILL, signal.SIGINT])
def test_a_signal_to_the_process_group_ends_it_the_same_way(script, tmp_path, sig):
    results = run_both(script, 'wait', tmp_path, signal_after=sig)
    (_, _, exec_code, _), (_, kind, fork_code, fork_log) = results
    assert kind == 'PreloadedProcess'
    assert exec_code == fork_code == -sig, results


def test_a_parent_that_ignores_sigint_does_not_pass_the_ignore_on(script, tmp_path):
    """
    SIGINT ignored here, as in a background job of a shell: still the end either way.

    An ignored signal stays ignored through exec; stop_processes stops a node with SIGINT
    first, so exec_spawn puts it back to its default in the child.
    """
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        results = run_both(script, 'wait', tmp_path, signal_after=signal.SIGINT)
    finally:
        signal.signal(signal.SIGINT, previous)
    (_, _, exec_code, exec_log), (_, kind, fork_code, fork_log) = results
    assert kind == 'PreloadedProcess'
    assert exec_code == fork_code == -signal.SIGINT, results
    assert 'KeyboardInterrupt' in exec_log and 'KeyboardInterrupt' in fork_log, results


def test_what_an_exec_would_give_differently_is_started_by_exec(script, tmp_path):
    # PYTHONPATH is read when the interpreter starts: a server started without it cannot
    # give it, so that command is exec'd (and still runs)
    env = {**os.environ, 'PYTHONPATH': str(tmp_path)}
    proc = preloaded.spawn([str(script), 'exit3'], processes.ros_environment(132, env),
                           tmp_path / 'pythonpath.log')
    assert isinstance(proc, subprocess.Popen) and proc.wait(timeout=30.0) == 3
    # a command that is not a script of this interpreter
    shell = preloaded.spawn(['/bin/sh', '-c', 'exit 4'], processes.ros_environment(132),
                            tmp_path / 'shell.log')
    assert isinstance(shell, subprocess.Popen) and shell.wait(timeout=30.0) == 4
    assert preloaded.late_only(processes.ros_environment(1), processes.ros_environment(2)) == ''
    assert preloaded.late_only({**os.environ, 'FLMPC_NO_JIT': '1'}, dict(os.environ)) == \
        'FLMPC_NO_JIT'


def test_a_node_forked_from_the_server_runs_and_stops_like_an_exec_d_one(tmp_path):
    """The real controller, both ways: the same first log lines and a clean SIGINT stop."""
    command = processes.node_command(processes.installed_executable('controller'))
    logs = []
    for how, spawn in (('exec', processes.exec_spawn), ('fork', preloaded.spawn)):
        log = tmp_path / f'{how}.log'
        proc = spawn(command, processes.ros_environment(133), log)
        deadline = time.monotonic() + 60.0
        while 'watchdog tripped' not in log.read_text() and time.monotonic() < deadline:
            assert proc.poll() is None, log.read_text()
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=10.0) == 0, log.read_text()
        logs.append([line.split('] ', 2)[-1] for line in log.read_text().splitlines()])
    assert logs[0][:3] == logs[1][:3], logs
    assert Path(tmp_path / 'fork.log').read_text().count('Traceback') == 0
