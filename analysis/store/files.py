"""Atomic file writes: every file taprelax writes goes through `atomic` (netCDF files
through `write_atomic`, which also makes them CF-1.8 files: analysis.store.cf).

A file is written under a temporary name in its own folder (`.NAME.PID.tmpSUFFIX`,
the suffix kept so that writers that look at it, like matplotlib, still do) and
then renamed over the target, so an interrupted job never leaves a file that
looks complete.  The writer holds the target's lock (`locked`) meanwhile, so the
temporary files of the target that it finds are stale (their writer was killed):
it removes them; `clean_stale_tmp` does the same for a whole folder, skipping
targets whose lock a live writer holds.  A damaged file is never deleted but set
aside (`set_aside`: renamed to NAME.corrupt-TIME).

A write is never cut short by SIGINT or SIGTERM: `atomic` holds them while it writes
(`signals_held`) and acts on them once the file is in place, so a signal at any moment
leaves the file either complete or absent, and a write that was started is finished.
A write that fails says its real cause (`write_failure`): a netCDF "HDF error" on a
full file system is the full file system.
"""
import errno
import os
import re
import shutil
import signal
import sys
import threading
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

from analysis.store.cf import conform


class OutputBusy(RuntimeError):
    """Another process holds the lock of the file this one wants to write."""


def _tmp_pattern(name):
    """The temporary files `atomic` writes for a target named `name` (any writer's pid)."""
    return re.compile(rf"\.{re.escape(name)}\.\d+\.tmp")


def atomic(path, write):
    """Write a file atomically: write(tmp) for a temporary path beside `path`, then rename it.

    Runs under the lock of `path` (unless this process holds it already) and first
    removes the stale temporary files of `path` that killed writers left.  SIGINT and
    SIGTERM wait until the file is in place (`signals_held`).

    Parameters
    ----------
    path : path
        The file to write (its folder is made when missing).
    write : callable
        write(tmp) writes the whole file to the path `tmp`.

    Raises
    ------
    OutputBusy
        When another process holds the lock of `path`.
    OSError
        ENOSPC when the write failed on a full file system, whatever netCDF said.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with signals_held(), (nullcontext() if os.path.abspath(lock_path(path)) in _HELD else locked(path)):
        tmp = _tmp_of(path)
        _remove_tmp_of(path, keep=tmp)
        try:
            write(tmp)
            os.replace(tmp, path)
        except Exception as exc:
            full = _out_of_space(exc, tmp.parent)      # seen while the temporary file still fills the disk
            _release(tmp)
            if full is None:
                raise
            raise full from exc
        finally:
            if tmp.exists():
                tmp.unlink()


def _release(tmp):
    """Let go of a temporary file that a failed netCDF write left open.

    When HDF5 fails to close a file (a full disk), it keeps its descriptor open for the
    rest of the process, and the file's space with it, even once removed.  Each such
    descriptor is pointed at /dev/null instead (never closed: HDF5 may still write to it),
    so the space is freed.  Linux only (/proc/self/fd); elsewhere nothing happens."""
    try:
        target = os.path.realpath(tmp)
        fds = os.listdir("/proc/self/fd")
    except OSError:
        return
    for fd in fds:
        try:
            if os.readlink(f"/proc/self/fd/{fd}") != target:
                continue
            null = os.open(os.devnull, os.O_RDWR)
            try:
                os.dup2(null, int(fd))
            finally:
                os.close(null)
        except (OSError, ValueError):
            continue


def _tmp_of(path, pid=None):
    """The temporary file `atomic` writes `path` to (this process's, or process `pid`'s)."""
    return path.with_name(f".{path.name}.{os.getpid() if pid is None else pid}.tmp{path.suffix}")


_FULL_BELOW = 1 << 20      # bytes available under which a failed write is taken as a full file system


def _out_of_space(exc, folder):
    """The OSError(ENOSPC) behind a failed write, or None.

    netCDF reports a full file system as "NetCDF: HDF error" (a RuntimeError), or, when it
    cannot even create the file, as "Permission denied" in a folder that may be written,
    without the errno; so such a write that fails while less than a MiB is available in
    its folder is taken as one."""
    if isinstance(exc, OSError) and not (exc.errno in (errno.EACCES, errno.EPERM) and os.access(folder, os.W_OK)):
        return None
    try:
        st = os.statvfs(folder)
    except OSError:
        return None
    if st.f_bavail * st.f_frsize >= _FULL_BELOW:
        return None
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(folder))


def write_failure(exc):
    """The cause of a failed write, in words, for a message.

    Parameters
    ----------
    exc : Exception
        What the write raised.

    Returns
    -------
    str
        The operating system's reason for an OSError ("no space left on device"), else
        the exception's type and message.
    """
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror[:1].lower() + exc.strerror[1:]
    return f"{type(exc).__name__}: {exc}"


_MAX_PID_DIGITS = 7        # Linux's pid_max is at most 2^22: pids have at most 7 digits


def name_problem(path):
    """Why the files a write of `path` makes cannot be named, or None.

    Beside `path` a write makes its temporary file (`.NAME.PID.tmpSUFFIX`) and its lock
    (`.NAME.lock`); a run also makes its progress folder (`NAME.parts`).  Each must be
    a valid file name: at most the file system's limit of bytes per name, and a name
    netCDF can encode (UTF-8).

    Parameters
    ----------
    path : str or Path
        The file to be written.

    Returns
    -------
    str or None
        The reason, worded to follow the path; None when every name is valid.
    """
    path = Path(path)
    try:
        os.path.abspath(path).encode("utf-8")
    except UnicodeEncodeError:
        return "is not valid UTF-8, which netCDF needs for a file's path: choose a name in UTF-8"
    name = path.name
    made = [_tmp_of(path, "9" * _MAX_PID_DIGITS).name, lock_path(path).name, name + ".parts"]
    longest = max(len(os.fsencode(m)) for m in made)
    limit = _name_max(path.parent)
    if longest > limit:
        size = len(os.fsencode(name))
        return (f"is a name of {size} bytes; the files written beside it (its temporary file, lock and "
                f"progress folder) add up to {longest - size} bytes to it, past this file system's limit of "
                f"{limit} bytes per name: choose a name of at most {limit - (longest - size)} bytes")
    return None


def _name_max(folder):
    """The file system's limit of bytes per file name in `folder` (or its nearest existing parent)."""
    folder = Path(os.path.abspath(folder))
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


class _Held:
    """The state of `signals_held` in this process: how deep, what arrived meanwhile."""
    depth = 0
    pending = []


HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def signals_held(act=True):
    """Hold SIGINT and SIGTERM while a file is written, so that no write is cut short.

    A signal that arrives meanwhile is recorded; when the outermost hold ends it is
    handed to the handler it would have reached (Ctrl-C's KeyboardInterrupt, the
    command line's Terminated), or, with `act` False, dropped: a run that is already
    stopping saves what it has and stops once.  Holding costs a few system calls per
    write, none per tap.  Outside the main thread signals are not held (Python delivers
    them to the main thread only).

    Parameters
    ----------
    act : bool
        Act on a signal that arrived while held when the hold ends.

    Yields
    ------
    None
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _Held.depth:                 # inside an outer hold: it acts on what arrives
        _Held.depth += 1
        try:
            yield
        finally:
            _Held.depth -= 1
        return
    before = {}
    _Held.depth, _Held.pending = 1, []
    try:
        for s in HELD_SIGNALS:
            before[s] = signal.signal(s, lambda signum, frame: _Held.pending.append(signum))
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        _Held.depth = 0
        pending, _Held.pending = _Held.pending, []
        if pending and act:
            _act_on(pending[0], before.get(pending[0], signal.SIG_DFL))


def _act_on(signum, handler):
    """Deliver a held signal to the handler it would have reached."""
    if callable(handler):
        handler(signum, None)
    elif handler == signal.SIG_DFL:
        signal.raise_signal(signum)        # the default: end the process as the signal would have


def _remove_tmp_of(path, keep=None):
    """Remove the temporary files of `path` (the caller holds its lock: their writers are gone)."""
    pattern = _tmp_pattern(path.name)
    removed = []
    try:
        siblings = list(path.parent.iterdir())
    except OSError:
        return removed
    for f in siblings:
        if f != keep and pattern.match(f.name) and f.is_file():
            try:
                f.unlink()
                removed.append(f)
            except OSError:
                pass
    return removed


_TMP = re.compile(r"\.(?P<name>.+)\.\d+\.tmp[^/]*")


def clean_stale_tmp(folder, recursive=True):
    """Remove the temporary files that killed writers left in a folder, each said on stderr.

    A temporary file whose target's lock a live writer holds is kept.

    Parameters
    ----------
    folder : path
        The folder (nothing happens when it is not one).
    recursive : bool
        Also the folders below it.

    Returns
    -------
    list of pathlib.Path
        The files removed.
    """
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    targets = set()
    for f in (folder.rglob if recursive else folder.glob)(".*.tmp*"):
        m = _TMP.fullmatch(f.name)
        if m and f.is_file():
            targets.add(f.parent / m.group("name"))
    for target in sorted(targets):
        try:
            with locked(target):
                removed += _remove_tmp_of(target)
        except OutputBusy:
            continue                       # being written now: its temporary file is live
        except OSError:
            continue
    for f in removed:
        print(f"taprelax: removed {f}, left by a writer that was killed", file=sys.stderr)
    return removed


def set_aside(path, why):
    """Set a damaged file aside: rename it to PATH.corrupt-TIME (never delete it), said on stderr.

    Parameters
    ----------
    path : path
        The damaged file.
    why : str
        What is wrong with it, for the warning.

    Returns
    -------
    pathlib.Path
        Its new path.
    """
    path = Path(path)
    stamp = time.strftime("%Y%m%dT%H%M%S")
    new = path.with_name(f"{path.name}.corrupt-{stamp}")
    n = 1
    while new.exists():
        new, n = path.with_name(f"{path.name}.corrupt-{stamp}-{n}"), n + 1
    os.replace(path, new)
    print(f"taprelax: warning: {path} {why}: set aside as {new.name}", file=sys.stderr)
    return new


def written_path(path):
    """The file a write to `path` reaches.

    A write (`atomic`) makes the missing folders of its path first, so a `..` after a
    missing folder climbs back out of the folder the write makes: `new/../r.nc` is the
    existing `r.nc`, which every check of an output must see before the write.

    Parameters
    ----------
    path : str or Path
        An output as given.

    Returns
    -------
    str or Path
        `path` itself when its folder exists (the filesystem then resolves it as the
        write will); else the path with its existing folders resolved and the `..` of
        its missing ones taken out.
    """
    p = Path(path)
    if p.parent.exists():
        return path
    parts = p.parts
    k = len(parts) - 1
    while k > 0 and not Path(*parts[:k]).exists():
        k -= 1
    base = os.path.realpath(Path(*parts[:k])) if k else os.getcwd()
    return Path(os.path.normpath(os.path.join(base, *parts[k:])))


def write_atomic(ds, path, encoding=None):
    """Write an xarray Dataset as a CF-1.8 netCDF4 file, atomically.

    Names, types and units are made CF-clean by analysis.store.cf.conform.

    Parameters
    ----------
    ds : xarray.Dataset
        The dataset.
    path : path
        The file to write.
    encoding : dict, optional
        {variable: netCDF4 encoding}: per-variable storage, e.g. compression.
    """
    ds, encoding = conform(ds, encoding)
    atomic(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding))


def copy_atomic(src, dst):
    """Copy the file `src` to `dst` atomically (`atomic`).

    Parameters
    ----------
    src, dst : path
        The file to copy and the file to write.
    """
    atomic(dst, lambda tmp: shutil.copyfile(src, tmp))


def write_text_atomic(path, text):
    """Write a text file atomically (`atomic`).

    Parameters
    ----------
    path : path
        The file to write.
    text : str
        Its whole content.
    """
    atomic(path, lambda tmp: Path(tmp).write_text(text))


_HELD = set()      # the locks this process holds (atomic writes under them take no second lock)


def lock_path(path):
    """The lock file of `path`: .NAME.lock beside it.

    Parameters
    ----------
    path : path

    Returns
    -------
    pathlib.Path
    """
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


@contextmanager
def locked(path):
    """Hold an exclusive lock on `path` (the file .NAME.lock beside it) while it is being made.

    The lock is the operating system's (flock), so a killed holder leaves no stale
    lock; the lock file holds the holder's process id.

    Parameters
    ----------
    path : path
        The file to be made.

    Raises
    ------
    OutputBusy
        At once, when another process holds the lock.
    """
    import fcntl
    lock = lock_path(path)
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise OutputBusy(f"{path} is being written by another run (process {holder}, lock {lock}): "
                             "wait for it to end or choose another output") from None
        try:                 # the holder before us may have removed the file we locked: lock the one there now
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    _HELD.add(os.path.abspath(lock))
    try:
        try:                 # the holder's pid, for the message of a run that finds the lock held
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError:      # a full disk: the lock holds all the same
            pass
        yield
    finally:
        _HELD.discard(os.path.abspath(lock))
        try:
            os.unlink(lock)
        except FileNotFoundError:
            pass
        os.close(fd)
