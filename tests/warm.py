"""`python ...` processes for the integration tests, forked from an interpreter that has already imported what a job
imports (torch with its compiler, MLflow, Hydra, DAQN), each ending without tearing every module down (on an AVX-512
EPYC: those imports 3.8 s, the teardown about 1 s; a tiny CartPole job 3.9 s cold, 0.9 s warm).

`Popen` and `run` take the arguments of `subprocess.Popen` and `subprocess.run` for a command
`[sys.executable, "run.py" | "-c" code | "-m" module, *args]`. The process is a real one, a child of the warm
interpreter (one per pytest worker, started on first use): its own pid, session, working folder, environment,
standard streams and exit status, killed by a signal as any other, its atexit handlers and threads ended as at a
normal exit. What it skips is only those imports and that teardown, so a test about what a command imports
(tests/test_pipeline.py, tests/test_envs.py), or about the interpreter's start, runs `subprocess` itself. Where
subprocess raises in the test before a process starts (a working folder that does not exist), a warm process says
so on its stderr and ends with code 1.
"""

import atexit
import contextlib
import json
import os
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from tests.conftest import CEILING, ROOT

# What a job's process imports before its first step (torch's optimiser imports its compiler on first use), with
# what they import in turn (torch, MLflow, Hydra).
PRELOADED = ("torch._dynamo", "mlflow.pyfunc", "daqn.cli", "daqn.pipeline", "daqn.study.sweep_run")
# The interpreter internals a warm child's end relies on (`_exit`: threading._shutdown, atexit._run_exitfuncs), read
# for these versions; on another, or with DAQN_TEST_COLD=1 (`make test-cold`), every process starts cold, as
# subprocess starts it
KNOWN_PYTHONS = ((3, 11), (3, 12), (3, 13))
COLD = (os.environ.get("DAQN_TEST_COLD") == "1" or sys.version_info[:2] not in KNOWN_PYTHONS
        or not hasattr(threading, "_shutdown") or not hasattr(atexit, "_run_exitfuncs"))  # fmt: skip

SERVE = """
import sys
from tests import warm
warm.serve(sys.argv[1])
"""

_socket: Path | None = None
_starting = threading.Lock()


def _socket_path() -> str:
    """The socket of this process's warm interpreter, started on first use."""
    global _socket
    with _starting:
        if _socket is None:
            folder = Path(tempfile.mkdtemp(prefix="daqn-warm-"))
            path, log = folder / "socket", folder / "warm.log"
            with open(log, "wb") as out:
                interpreter = subprocess.Popen([sys.executable, "-c", SERVE, str(path)], cwd=ROOT,
                                               stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)  # fmt: skip
            atexit.register(interpreter.kill)
            deadline = time.monotonic() + CEILING
            while not path.exists():
                if interpreter.poll() is not None or time.monotonic() > deadline:
                    said = log.read_text()[-3000:]
                    raise RuntimeError(f"the warm interpreter did not start (exit code {interpreter.poll()}): {said}")
                time.sleep(0.05)
            _socket = path
        return str(_socket)


class WarmPopen(subprocess.Popen):
    """subprocess.Popen, the process forked from the warm interpreter (the module's docstring)."""

    def _execute_child(self, args, executable, preexec_fn, close_fds, pass_fds, cwd, env, startupinfo, creationflags,
                       shell, p2cread, p2cwrite, c2pread, c2pwrite, errread, errwrite, restore_signals, gid, gids, uid,
                       umask, start_new_session, process_group):  # fmt: skip
        args = [os.fspath(a) for a in args]
        if args[0] != sys.executable or len(args) < 2 or shell or executable or preexec_fn:
            raise ValueError(f"a warm process runs `{sys.executable} script|-c|-m ...`, not {args[:2]}")
        request = {"argv": args[1:], "cwd": os.fspath(cwd or os.getcwd()), "env": dict(os.environ if env is None else env),
                   "new_session": bool(start_new_session)}  # fmt: skip
        # The test's own standard streams where a stream is not redirected, as a child of the test would inherit them
        fds = [fd if fd != -1 else standard for standard, fd in enumerate((p2cread, c2pwrite, errwrite))]
        self._warm = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._warm.connect(_socket_path())
            socket.send_fds(self._warm, [json.dumps(request).encode()], fds)
            self.pid = int(self._warm.recv(64))
        finally:
            self._close_pipe_fds(p2cread, p2cwrite, c2pread, c2pwrite, errread, errwrite)
        self._child_created = True

    def _try_wait(self, wait_flags):
        """(pid, wait status) once the warm interpreter has reaped the process, else (0, 0) under WNOHANG."""
        if wait_flags & os.WNOHANG and not select.select([self._warm], [], [], 0)[0]:
            return 0, 0
        status = self._warm.recv(64)
        self._warm.close()
        if not status:
            raise ChildProcessError(f"the warm interpreter ended before its process {self.pid} did")
        return self.pid, int(status)

    def _internal_poll(self, _deadstate=None, **_):
        """poll(): the exit code once the warm interpreter has sent it, else None."""
        if self.returncode is None and self._waitpid_lock.acquire(False):
            try:
                if self.returncode is None:
                    pid, status = self._try_wait(os.WNOHANG)
                    if pid:
                        self._handle_exitstatus(status)
            except OSError:
                if _deadstate is not None:
                    self.returncode = _deadstate
            finally:
                self._waitpid_lock.release()
        return self.returncode


Popen: type[subprocess.Popen] = subprocess.Popen if COLD else WarmPopen


def run(args, *, input=None, capture_output=False, timeout=None, check=False, **kwargs) -> subprocess.CompletedProcess:
    """subprocess.run, the process forked from the warm interpreter."""
    if capture_output:
        kwargs["stdout"] = kwargs["stderr"] = subprocess.PIPE
    if input is not None:
        kwargs["stdin"] = subprocess.PIPE
    with Popen(args, **kwargs) as process:
        try:
            stdout, stderr = process.communicate(input, timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate()
            raise
    done = subprocess.CompletedProcess(process.args, process.poll(), stdout, stderr)
    if check:
        done.check_returncode()
    return done


def serve(path: str) -> None:
    """Import PRELOADED, then fork one child per request on the socket at `path` and send each its exit status."""
    import importlib

    for module in PRELOADED:
        importlib.import_module(module)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(path + ".new")
    listener.listen(64)
    os.rename(path + ".new", path)  # bound and listening once seen
    parent, children = os.getppid(), {}
    while os.getppid() == parent:  # a warm interpreter whose pytest worker has gone ends too
        if select.select([listener], [], [], 0.02)[0]:
            connection, _ = listener.accept()
            message, fds, _, _ = socket.recv_fds(connection, 1 << 20, 3)
            if not message or len(fds) != 3:  # a test that went before it asked
                for fd in fds:
                    os.close(fd)
                connection.close()
                continue
            sys.stdout.flush()  # nothing of this interpreter's output may be written again by a child
            sys.stderr.flush()
            if threading.active_count() != 1:  # a fork copies one thread: another's locks would stay held in the child
                raise RuntimeError(f"the warm interpreter runs {threading.active_count()} threads; it forks only with one: "
                                   f"{', '.join(t.name for t in threading.enumerate())}")  # fmt: skip
            pid = os.fork()
            if pid == 0:
                listener.close()
                for other in children.values():
                    other.close()
                connection.close()
                _exit(_child(json.loads(message), fds))
            for fd in fds:
                os.close(fd)
            with contextlib.suppress(OSError):  # its test has gone: the child is reaped all the same
                connection.send(str(pid).encode())
            children[pid] = connection
        while children:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                break
            connection = children.pop(pid)
            with contextlib.suppress(OSError):  # its test has gone
                connection.send(str(status).encode())
            connection.close()


def _exit(code: object) -> None:
    """End this child as the interpreter ends a program (its threads joined, then its atexit handlers, its streams
    flushed), less the teardown of every module, which a process about to end need not do (about 1 s here)."""
    import atexit

    threading._shutdown()  # type: ignore[attr-defined]  # what the interpreter's own exit calls first
    atexit._run_exitfuncs()
    if code is not None and not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # a stream its reader has closed
            stream.flush()
    os._exit(code or 0)


def _child(request: dict, fds: list[int]) -> object:
    """Run the request's command in this freshly forked child, as `python *argv` would; its exit code (whatever
    fails here, a folder that does not exist included, ends this child: it never serves as the warm interpreter)."""
    import random
    import runpy
    import traceback
    import types

    import numpy as np

    try:
        if request["new_session"]:
            os.setsid()
        for standard, fd in enumerate(fds):
            os.dup2(fd, standard)
        for fd in set(fds) - {0, 1, 2}:
            os.close(fd)
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        random.seed()  # a fresh process draws its own seeds: not the warm interpreter's
        np.random.seed()  # noqa: NPY002  (numpy's global state: what a fresh process seeds from the OS)
        argv = request["argv"]
        if argv[0] == "-c":
            sys.argv, sys.path[0] = ["-c", *argv[2:]], ""
            main = types.ModuleType("__main__")
            sys.modules["__main__"] = main
            exec(compile(argv[1], "<string>", "exec"), main.__dict__)
        elif argv[0] == "-m":
            sys.argv, sys.path[0] = [argv[1], *argv[2:]], os.getcwd()
            runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
        else:
            sys.argv, sys.path[0] = argv, os.path.dirname(os.path.abspath(argv[0]))
            runpy.run_path(argv[0], run_name="__main__")
    except SystemExit as done:
        return done.code
    except BaseException:
        traceback.print_exc()
        return 1
    return 0
