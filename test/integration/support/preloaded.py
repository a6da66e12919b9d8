"""
Start the tests' node processes from a preloaded Python: a fork server for the test workers.

Each node process spends most of its start-up CPU importing numpy, scipy and numba and
loading the controller's compiled kernels from numba's cache: the same work in each of the
suite's node starts, about 150 (docs/testing.md, "Node start-ups"; the figures in
docs/history.md). This module keeps one server per test worker that has done that work
once, and forks each node from it:

- the child is a real, separate process: its own session (``os.setsid``, so
  ``os.killpg(pid, ...)`` reaches it), its own stdin/stdout/stderr (/dev/null and the log
  file), its own environment, cwd and ``sys.argv``; it runs the installed executable's
  script as ``python <script>`` would (``runpy``, ``__name__ == '__main__'``), then exits
  as the interpreter does (non-daemon threads joined, atexit run) with the same exit code;
- nothing of ROS is loaded before the fork (not even rclpy's libraries, which start
  threads of the middleware when loaded): the child's middleware is all its own;
- only what an exec would give identically is shared: a command is forked only if it is
  a script run by this very interpreter (the same path: a venv is its path), with an
  environment that differs from the server's only in variables read after start-up
  (ROS_DOMAIN_ID and the discovery range, Fast DDS profiles, ROS logging,
  FLMPC_CONFIG_DIR); anything else (another interpreter, PYTHONPATH, FLMPC_NO_JIT, numba's
  or BLAS's variables, interpreter flags) is started with a plain exec, as before.
  Variables the preloaded modules set on import are set in the child as the import would.

The parts of the suite that test start-up itself (the install layout, ``--help``, the exit
codes of a broken install) start their processes with ``subprocess`` directly and never
come here. ``FLMPC_TEST_PRELOAD=0`` turns it off.

Server: ``python preloaded.py SOCKET``. Client: ``spawn(command, env, log_path)``, a drop-in
for ``flmpc_ros.ros.processes.spawn``; it returns a ``PreloadedProcess`` (Popen's pid, poll,
wait, returncode, send_signal, terminate, kill, args).
"""

import atexit
import json
import os
import random
import runpy
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback

from flmpc_ros.ros import processes  # stdlib and yaml only: nothing the children differ in

# Read by the child's code after the fork (rcl at init, Fast DDS at participant creation,
# the node's own start-up), never by the preloaded imports: these may differ per node.
LATE_VARIABLES = frozenset({
    'ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS', 'ROS_LOCALHOST_ONLY',
    'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
    'FASTDDS_BUILTIN_TRANSPORTS', 'ROS_LOG_DIR', 'ROS_HOME', 'RCUTILS_LOGGING_BUFFERED_STREAM',
    'RCUTILS_COLORIZED_OUTPUT', 'RCUTILS_CONSOLE_OUTPUT_FORMAT', 'RCUTILS_LOGGING_USE_STDOUT',
    'FLMPC_CONFIG_DIR', 'PYTHONUNBUFFERED', 'PYTEST_CURRENT_TEST'})
# What every node imports before any ROS: numpy, scipy, numba and the core. No rclpy (its
# native libraries start threads of the middleware when loaded) and no pymavlink (it reads
# MAVLINK20 when imported): the children import those themselves.
PRELOAD_MODULES = ('numpy', 'scipy.spatial.transform', 'scipy.optimize', 'numba', 'yaml',
                   'flmpc_ros.core.config', 'flmpc_ros.core.controllers',
                   'flmpc_ros.core.estimator', 'flmpc_ros.sim.scenario',
                   'flmpc_ros.sim.simulation', 'flmpc_ros.sim.autopilot')
NOT_PRELOADED = ('rclpy', 'pymavlink')
WARM_CONTROLLERS = ('flmpc', 'flmpc_rate', 'cascaded')
START_TIMEOUT_S = 120.0      # a cold numba cache compiles the kernels first


def _is_our_script(path: str) -> bool:
    """Return whether ``path`` is a Python script whose interpreter is this one."""
    try:
        with open(path, 'rb') as handle:
            first = handle.readline(512)
    except OSError:
        return False
    if not first.startswith(b'#!'):
        return False
    interpreter = first[2:].strip().split(b' ')[0].decode(errors='replace')
    return os.path.abspath(interpreter) == os.path.abspath(sys.executable)


def script_of(command) -> list:
    """Return ``[script, *args]`` if ``command`` runs a script on this interpreter, else []."""
    command = [str(part) for part in command]
    if not command:
        return []
    if os.path.abspath(command[0]) == os.path.abspath(sys.executable):
        if len(command) > 1 and command[1].endswith('.py') and os.path.isfile(command[1]):
            return command[1:]
        return []
    return command if _is_our_script(command[0]) else []


def late_only(env, base) -> str:
    """Return '' if ``env`` differs from ``base`` only in LATE_VARIABLES, else the first other."""
    for key in sorted(set(env) | set(base)):
        if env.get(key) != base.get(key) and key not in LATE_VARIABLES:
            return key
    return ''


# ---- the server ------------------------------------------------------------------------

def _preload():
    for name in PRELOAD_MODULES:
        __import__(name)
    loaded = [name for name in NOT_PRELOADED if name in sys.modules]
    if loaded:
        raise SystemExit(f'preloaded.py: the preload imported {", ".join(loaded)}; '
                         'fix PRELOAD_MODULES')
    from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
    from flmpc_ros.core.controllers import make_controller
    quad = load_quadrotor_params()
    for name in WARM_CONTROLLERS:
        make_controller(name, load_controller_settings(overrides={'controller_type': name}), quad)


def _exit_code(error: SystemExit) -> int:
    code = error.code
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xff
    print(code, file=sys.stderr)
    return 1


def _child(request: dict, set_by_imports: dict, ready_fd: int, server_fds) -> int:
    """Become the node: the process state an exec would give, then its script."""
    os.setsid()
    null = os.open(os.devnull, os.O_RDONLY)
    log = os.open(request['log_path'], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(null, 0)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(null)
    os.close(log)
    os.write(ready_fd, b'1')      # its own session and its output in place: the pid is usable
    os.close(ready_fd)
    signal.set_wakeup_fd(-1)
    for sig in (signal.SIGCHLD, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for fd in server_fds:         # the server's sockets and pipes are not the node's
        try:
            os.close(fd)
        except OSError:
            pass
    processes.die_with_parent()   # with the server, as an exec'd node dies with its parent
    os.chdir(request['cwd'])
    os.environ.clear()
    os.environ.update(request['env'])
    os.environ.update(set_by_imports)
    argv = request['argv']
    sys.argv = list(argv)
    sys.path[0] = os.path.dirname(os.path.abspath(argv[0]))
    random.seed()                 # a fresh process's seeds, not the server's
    sys.modules['numpy'].random.seed()
    try:
        runpy.run_path(argv[0], run_name='__main__')
        code = 0
    except SystemExit as error:
        code = _exit_code(error)
    except KeyboardInterrupt:
        traceback.print_exc()
        code = -signal.SIGINT
    except BaseException:  # noqa: B902 - the interpreter's own last resort
        traceback.print_exc()
        code = 1
    try:
        threading._shutdown()     # the interpreter joins non-daemon threads at exit
    except Exception:  # noqa: B902
        pass
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: B902
            pass
    if code == -signal.SIGINT:    # an uncaught KeyboardInterrupt ends the interpreter so
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)
    return code


def serve(socket_path: str):
    """Preload, then fork a node for each request on ``socket_path`` until the socket goes."""
    base_env = dict(os.environ)
    _preload()
    set_by_imports = {key: value for key, value in os.environ.items()
                      if base_env.get(key) != value}
    os.environ.clear()
    os.environ.update(base_env)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(socket_path + '.tmp')
    server.listen(16)
    os.rename(socket_path + '.tmp', socket_path)   # the client waits for this name
    waiting = {}                                   # child pid -> the connection to answer
    sys.stdout.flush()
    while True:
        try:
            readable, _, _ = select.select([server, wake_r], [], [], 1.0)
        except InterruptedError:
            readable = []
        if wake_r in readable:
            os.read(wake_r, 512)
        _reap(waiting)
        if not os.path.exists(socket_path):
            return
        if server not in readable:
            continue
        connection, _ = server.accept()
        try:
            request = json.loads(_read_line(connection))
        except (OSError, ValueError):
            connection.close()
            continue
        sys.stdout.flush()
        sys.stderr.flush()
        ready_r, ready_w = os.pipe()
        pid = os.fork()
        if pid == 0:
            code = 1
            try:    # whatever happens, the child never returns into this loop
                os.close(ready_r)
                server_fds = [server.fileno(), connection.fileno(), wake_r, wake_w] + \
                    [c.fileno() for c in waiting.values()]
                code = _child(request, set_by_imports, ready_w, server_fds)
            finally:
                os._exit(code)
        os.close(ready_w)
        os.read(ready_r, 1)         # killpg(pid) reaches the child from here on
        os.close(ready_r)
        waiting[pid] = connection
        try:
            connection.sendall(json.dumps({'pid': pid}).encode() + b'\n')
        except OSError:
            pass


def _read_line(connection) -> str:
    data = b''
    while not data.endswith(b'\n'):
        chunk = connection.recv(65536)
        if not chunk:
            break
        data += chunk
    return data.decode()


def _reap(waiting: dict):
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        connection = waiting.pop(pid, None)
        if connection is not None:
            try:
                connection.sendall(json.dumps({'status': status}).encode() + b'\n')
            except OSError:
                pass
            connection.close()


# ---- the client (in the test worker) ---------------------------------------------------

class PreloadedProcess:
    """A node forked by the server, with the parts of Popen's interface the suite uses."""

    def __init__(self, connection, pid: int, args):
        self._connection, self.pid, self.args = connection, pid, list(args)
        self.returncode = None
        self._buffer = b''

    def _receive(self, timeout) -> bool:
        if self.returncode is not None:
            return True
        ready, _, _ = select.select([self._connection], [], [], timeout)
        if not ready:
            return False
        chunk = self._connection.recv(4096)
        if not chunk:              # the server is gone, and with it (PDEATHSIG) the child
            self.returncode = -signal.SIGKILL
            self._connection.close()
            return True
        self._buffer += chunk
        if self._buffer.endswith(b'\n'):
            status = json.loads(self._buffer.decode().strip().splitlines()[-1])['status']
            self.returncode = os.waitstatus_to_exitcode(status)
            self._connection.close()
            return True
        return False

    def poll(self):
        self._receive(0.0)
        return self.returncode

    def wait(self, timeout=None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.returncode is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0.0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            self._receive(left)
        return self.returncode

    def send_signal(self, sig):
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self):
        self.send_signal(signal.SIGTERM)

    def kill(self):
        self.send_signal(signal.SIGKILL)


class Server:
    """This worker's server: started at the first node start, stopped at exit."""

    def __init__(self):
        self.directory = tempfile.mkdtemp(prefix='flmpc-preloaded-')
        self.socket_path = os.path.join(self.directory, 'server')
        self.log_path = os.path.join(self.directory, 'server.log')
        self.env = None
        self.proc = None
        self.broken = ''

    def start(self, env) -> bool:
        """Start the server with ``env``; return whether it answers."""
        self.env = dict(env)
        with open(self.log_path, 'wb') as log:
            self.proc = subprocess.Popen(
                [sys.executable, __file__, self.socket_path], env=self.env, stdout=log,
                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True,
                preexec_fn=processes.die_with_parent)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not os.path.exists(self.socket_path):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.broken = (f'the preloaded server did not start (log: {self.log_path}); '
                               'node processes start by exec')
                print(self.broken, file=sys.stderr)
                self.stop()
                return False
            time.sleep(0.05)
        atexit.register(self.stop)
        return True

    def stop(self):
        try:
            os.unlink(self.socket_path)
        except OSError:
            pass
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def fork(self, script_argv, env, log_path):
        """Return the forked node, or None where an exec is needed."""
        if late_only(env, self.env):
            return None
        connection = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            connection.connect(self.socket_path)
            connection.sendall(json.dumps({'argv': script_argv, 'env': dict(env),
                                           'cwd': os.getcwd(),
                                           'log_path': str(log_path)}).encode() + b'\n')
            reply = b''
            while not reply.endswith(b'\n'):
                chunk = connection.recv(4096)
                if not chunk:
                    raise OSError('the preloaded server closed the connection')
                reply += chunk
        except OSError as error:
            connection.close()
            self.broken = f'the preloaded server failed ({error}); node processes start by exec'
            print(self.broken, file=sys.stderr)
            return None
        return PreloadedProcess(connection, json.loads(reply)['pid'], script_argv)


_server = None


def spawn(command, env, log_path):
    """``processes.spawn`` through this worker's server where that is what an exec would do."""
    global _server
    argv = script_of(command)
    if argv:
        if _server is None:
            _server = Server()
            _server.start(processes.ros_environment(0, env))
        if not _server.broken:
            proc = _server.fork(argv, env, log_path)
            if proc is not None:
                return proc
    return processes.exec_spawn(command, env, log_path)


def install():
    """Make ``flmpc_ros.ros.processes`` start nodes here (unless FLMPC_TEST_PRELOAD=0)."""
    if os.environ.get('FLMPC_TEST_PRELOAD', '1') == '0':
        return
    processes.spawn = spawn


if __name__ == '__main__':
    serve(sys.argv[1])
