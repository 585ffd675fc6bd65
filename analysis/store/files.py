"""Atomic file writes: every file taprelax writes goes through `atomic`.

A file is written under a temporary name in its own folder (`.NAME.PID.tmpSUFFIX`,
the suffix kept so that writers that look at it, like matplotlib, still do) and
then renamed over the target, so an interrupted job never leaves a file that
looks complete.
"""
import os
import shutil
from pathlib import Path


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
    """An xarray Dataset as netCDF4 (`encoding`: per-variable storage, e.g. compression)."""
    atomic(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding))


def copy_atomic(src, dst):
    atomic(dst, lambda tmp: shutil.copyfile(src, tmp))


def write_text_atomic(path, text):
    atomic(path, lambda tmp: Path(tmp).write_text(text))
