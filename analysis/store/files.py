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
"""
import os
import re
import shutil
import sys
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
    removes the stale temporary files of `path` that killed writers left.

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
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with (nullcontext() if os.path.abspath(lock_path(path)) in _HELD else locked(path)):
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{path.suffix}")
        _remove_tmp_of(path, keep=tmp)
        try:
            write(tmp)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()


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
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _HELD.add(os.path.abspath(lock))
    try:
        yield
    finally:
        _HELD.discard(os.path.abspath(lock))
        try:
            os.unlink(lock)
        except FileNotFoundError:
            pass
        os.close(fd)
