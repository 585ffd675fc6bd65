"""Run workflow jobs' `python -m analysis.cli ...` without a process start each.

A job of the workflow is a fresh Python process: imports, numba's cache load, a first
xarray Variable.  For building a large results tree quickly (benchmarks/rehearsal.py)
that start dominates, so this module keeps one warm process (the server: taprelax
imported, every MC kernel loaded by one tiny run) and forks it for each job.  A job's
command reaches the server through a shim: an executable that stands in for the
Python interpreter of the Snakemake process (the workflow runs `<sys.executable> -m
analysis.cli`), sends its command line, working folder, environment and standard
streams to the server, and exits with the forked job's exit status.  Anything else
the shim is asked to run (the workflow's Python scripts) it hands to the real
interpreter.  The forked job runs `analysis.cli.main` on the same arguments as the
process would, so the files it writes are those of an ordinary run.

    python benchmarks/forkserver.py serve SOCKET SCENE      (what `ForkServer` starts)
"""
import array
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SHIM = '''#!{python} -IS
# Stands in for the Python interpreter: `-m analysis.cli ...` runs in a fork of the warm
# server at {socket!r}; anything else runs in the real interpreter.
import array, json, os, socket, sys
if sys.argv[1:3] != ["-m", "analysis.cli"]:
    os.execv({python!r}, [{python!r}] + sys.argv[1:])
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.connect({socket!r})
msg = json.dumps({{"argv": sys.argv[3:], "cwd": os.getcwd(), "env": dict(os.environ)}}).encode()
s.sendmsg([len(msg).to_bytes(8, "big") + msg],
          [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", [0, 1, 2]))])
rc = b""
while not rc.endswith(b"\\n"):
    got = s.recv(16)
    if not got:
        sys.exit(1)
    rc += got
sys.exit(int(rc))
'''


def _receive(conn):
    """The request (dict) and the three standard-stream descriptors a shim sent."""
    fds = array.array("i")
    data, ancdata, _, _ = conn.recvmsg(1 << 20, socket.CMSG_LEN(3 * fds.itemsize))
    for level, kind, payload in ancdata:
        if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
            fds.frombytes(payload[:len(payload) - len(payload) % fds.itemsize])
    size = int.from_bytes(data[:8], "big")
    data = data[8:]
    while len(data) < size:
        more = conn.recv(size - len(data))
        if not more:
            raise EOFError("shim hung up")
        data += more
    return json.loads(data), list(fds)


def _job(request, fds):
    """In the forked child: become the job (streams, folder, environment) and run it."""
    for target, fd in enumerate(fds):
        os.dup2(fd, target)
        os.close(fd)
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    argv = request["argv"]
    if argv[:1] in (["simulate"], ["segment"]):
        sys.modules.setdefault("dask", None)       # as analysis/cli.py's __main__ does
    sys.argv = [str(ROOT / "analysis" / "cli.py"), *argv]
    from analysis import cli
    try:
        rc = cli.main(argv)
    except SystemExit as exc:                      # argparse
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:                          # noqa: BLE001 - a job's crash is its exit status
        import traceback
        traceback.print_exc()
        rc = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc or 0)


def serve(path, scene):
    """Warm up (import taprelax, run `scene` for one tap), then fork a job per request.

    Parameters
    ----------
    path : str
        The UNIX socket to listen on.
    scene : str
        A tiny scene run once before serving, so that its kernels are loaded.
    """
    from analysis import cli
    with tempfile.TemporaryDirectory() as tmp:
        with open(os.devnull, "w") as quiet:
            saved = os.dup(1), os.dup(2)
            os.dup2(quiet.fileno(), 1)
            os.dup2(quiet.fileno(), 2)
            try:
                rc = cli.main(["simulate", scene, "--taps", "1", "--out", os.path.join(tmp, "warm.nc")])
            finally:
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
        if rc:
            raise SystemExit(f"forkserver: the warm-up run of {scene} failed ({rc})")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(256)
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ)
    running = {}                                  # pid -> the connection to answer
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    print("ready", flush=True)
    while True:
        for _ in sel.select(timeout=0.02):
            conn, _ = listener.accept()
            try:
                request, fds = _receive(conn)
            except (OSError, EOFError, ValueError):
                conn.close()
                continue
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                listener.close()
                conn.close()
                _job(request, fds)
            for fd in fds:
                os.close(fd)
            running[pid] = conn
        while running:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                break
            conn = running.pop(pid, None)
            if conn is not None:
                try:
                    conn.sendall(f"{os.waitstatus_to_exitcode(status) % 256}\n".encode())
                except OSError:
                    pass
                conn.close()


class ForkServer:
    """A running server and its shim, as a context manager.

    Parameters
    ----------
    folder : str or Path
        Where the socket and the shim go (a short path: a socket's name is limited).
    scene : str or Path
        The scene of the warm-up run.
    env : dict
        The server's environment (PYTHONPATH: the tree whose taprelax it runs).

    Attributes
    ----------
    shim : Path
        The executable to stand in for the interpreter.
    cpu_s : float
        After the context: the CPU time (s) of the server and of every job it ran.
    """

    def __init__(self, folder, scene, env):
        self.folder = Path(folder)
        self.scene = str(scene)
        self.env = env
        self.socket = self.folder / "fork.sock"
        self.shim = self.folder / "python"

    def __enter__(self):
        self.folder.mkdir(parents=True, exist_ok=True)
        self.socket.unlink(missing_ok=True)
        self.shim.write_text(SHIM.format(python=os.path.realpath(sys.executable), socket=str(self.socket)))
        self.shim.chmod(0o755)
        self.process = subprocess.Popen([sys.executable, __file__, "serve", str(self.socket), self.scene],
                                        env=self.env, stdout=subprocess.PIPE, text=True)
        line = self.process.stdout.readline()
        if line.strip() != "ready":
            self.process.kill()
            raise RuntimeError(f"forkserver did not start (exit status {self.process.wait()})")
        return self

    def __exit__(self, *exc):
        self.process.terminate()
        for _ in range(300):
            pid, status, usage = os.wait4(self.process.pid, os.WNOHANG)
            if pid:
                break
            time.sleep(0.1)
        else:
            self.process.kill()
            pid, status, usage = os.wait4(self.process.pid, 0)
        self.process.returncode = os.waitstatus_to_exitcode(status)
        self.cpu_s = usage.ru_utime + usage.ru_stime     # the server's and every job's it forked
        self.socket.unlink(missing_ok=True)
        return False


if __name__ == "__main__":
    if sys.argv[1:2] == ["serve"] and len(sys.argv) == 4:
        sys.path.append(str(ROOT))      # the repo as a fallback: PYTHONPATH wins
        serve(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit(__doc__.rsplit("\n\n", 1)[-1].strip())
