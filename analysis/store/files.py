"""Atomic file writes: every file taprelax writes goes through `atomic` (netCDF files
through `write_atomic`, which also makes them CF-1.8 files: analysis.store.cf).

A file is written under a temporary name in its own folder (`.NAME.PID.tmpSUFFIX`,
the suffix kept so that writers that look at it, like matplotlib, still do) and
then renamed over the target, so an interrupted job never leaves a file that
looks complete.
"""
import os
import shutil
from contextlib import contextmanager
from pathlib import Path


class OutputBusy(RuntimeError):
    """Another process holds the lock of the file this one wants to write."""


def atomic(path, write):
    """Call write(tmp) for a temporary path beside `path`, then rename it to `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_atomic(ds, path, encoding=None):
    """An xarray Dataset as a CF-1.8 netCDF4 file (`encoding`: per-variable storage, e.g.
    compression); names, types and units are made CF-clean by analysis.store.cf.conform."""
    from analysis.store.cf import conform
    ds, encoding = conform(ds, encoding)
    atomic(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding))


def copy_atomic(src, dst):
    atomic(dst, lambda tmp: shutil.copyfile(src, tmp))


def write_text_atomic(path, text):
    atomic(path, lambda tmp: Path(tmp).write_text(text))


def lock_path(path):
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


@contextmanager
def locked(path):
    """Hold an exclusive lock on `path` (the file .NAME.lock beside it) while it is being
    made; a second process asking for it fails at once with OutputBusy.  The lock is the
    operating system's (flock), so a killed holder leaves no stale lock."""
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
    try:
        yield
    finally:
        try:
            os.unlink(lock)
        except FileNotFoundError:
            pass
        os.close(fd)
