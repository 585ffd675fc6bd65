"""Faults in the write windows of a run lose nothing: a progress save that fails costs
only itself, and a failed or impossible write names its real cause."""
import errno
import os
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from hostile_helpers import MC_TINY, cli, scene  # noqa: F401 (fixtures)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """mc_tiny to tap 5 in one run: what every interrupted and resumed run must equal."""
    from analysis.cli import main
    out = tmp_path_factory.mktemp("whole") / "r.nc"
    assert main(["simulate", str(MC_TINY), "--taps", "5", "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        return ds["nu"].values.copy()


# --- a progress save that fails costs nothing but itself --------------------------------------

def fail_writes(monkeypatch, where, exc):
    """Every realization write to a path for which where(path) holds raises `exc`."""
    from analysis.store import realization
    real = realization.write_realization
    failed = []

    def write(ds, path):
        if where(Path(path)):
            failed.append(path)
            raise exc
        return real(ds, path)
    monkeypatch.setattr(realization, "write_realization", write)
    return failed


def test_progress_saves_on_a_full_disk_warn_once_and_the_run_finishes(capsys, tmp_path, monkeypatch,
                                                                      uninterrupted):
    out = tmp_path / "r.nc"
    failed = fail_writes(monkeypatch, lambda p: p.parent.name == "r.nc.parts", OSError(errno.ENOSPC, "No space left on device"))
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", "5", "--out", out, "--checkpoint-seconds", "0")
    assert rc == 0 and failed, err
    assert err.count("could not save progress") == 1 and "(no space left on device)" in err, err
    with xr.open_dataset(out) as ds:
        assert ds.attrs["status"] == "complete" and ds["nu"].values.tobytes() == uninterrupted.tobytes()


def test_a_netcdf_hdf_error_on_a_full_disk_is_named_as_one_and_the_result_is_kept(capsys, tmp_path, monkeypatch):
    """netCDF says "HDF error" when the disk is full: the warning and the final message say
    "no space left on device", and the finished result is kept where it can be written."""
    import tempfile
    from collections import namedtuple
    full, elsewhere = tmp_path / "full", tmp_path / "elsewhere"
    full.mkdir()
    elsewhere.mkdir()
    real_write, real_statvfs = xr.Dataset.to_netcdf, os.statvfs

    def to_netcdf(self, path, *args, **kwargs):
        if str(path).startswith(str(full)):
            raise RuntimeError("NetCDF: HDF error")
        return real_write(self, path, *args, **kwargs)
    statvfs = namedtuple("statvfs", "f_bavail f_frsize")

    def no_room(path):
        return statvfs(0, 4096) if str(path).startswith(str(full)) else real_statvfs(path)
    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf)
    monkeypatch.setattr(os, "statvfs", no_room)
    monkeypatch.setattr(tempfile, "tempdir", str(elsewhere))
    out = full / "r.nc"
    monkeypatch.setattr("analysis.run.output._probe_write", lambda *a: None)     # the probe passed: room then
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", "3", "--out", out, "--checkpoint-seconds", "0")
    assert rc == 1 and "HDF error" not in err, err
    assert err.count("could not save progress") == 1 and "(no space left on device)" in err, err
    assert f"could not write {out} (no space left on device)" in err and f"is kept in {elsewhere}" in err, err
    kept = Path(err.split("is kept in ")[1].split()[0])
    with xr.open_dataset(kept) as ds:
        assert ds.attrs["status"] == "complete" and ds.sizes["tap"] == 4


def test_a_parts_path_that_is_a_file_is_refused_before_any_work(capsys, tmp_path, scene, monkeypatch):
    from analysis.run.realization import Realization
    ran = []
    monkeypatch.setattr(Realization, "run", lambda self, **k: ran.append(1))
    out = tmp_path / "r.nc"
    Path(f"{out}.parts").write_text("notes\n")
    rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--out", out)
    assert rc == 2 and f"{out}.parts exists and is not a folder" in err and not ran, err
    assert Path(f"{out}.parts").read_text() == "notes\n" and not out.exists()


# --- the real cause of a name that cannot be written ------------------------------------------

def test_an_out_that_is_not_utf8_is_refused_naming_that(capsys, tmp_path, scene):
    out = tmp_path / os.fsdecode(b"\xff.nc")
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", out)
    assert rc == 2 and "not valid UTF-8" in err and "attributes" not in err, err
    assert list(tmp_path.iterdir()) == [scene]


def test_an_out_name_too_long_for_the_files_beside_it_is_refused_up_front(capsys, tmp_path, scene):
    """A name leaves room for its temporary file `.NAME.PID.tmp.nc` (16 bytes more, for any
    pid): up to NAME_MAX - 16 bytes it is written, beyond it refused naming --out and the
    limit, never failing on a probe file."""
    limit = os.pathconf(tmp_path, "PC_NAME_MAX")
    for size in (limit - 15, limit - 10, limit):
        out = tmp_path / ("a" * (size - 3) + ".nc")
        rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", out)
        assert rc == 2 and err.startswith(f"taprelax: error: --out {out}: is a name of {size} bytes"), err
        assert f"limit of {limit} bytes" in err and f"at most {limit - 16} bytes" in err and "probe" not in err, err
    out = tmp_path / ("a" * (limit - 19) + ".nc")
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", out)
    assert rc == 0 and out.is_file(), err
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name, scene.name]


def test_a_full_disk_at_the_final_write_names_it_and_where_the_result_is(capsys, tmp_path, scene, monkeypatch):
    out = tmp_path / "r.nc"
    fail_writes(monkeypatch, lambda p: p == out, OSError(errno.ENOSPC, "No space left on device"))
    rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--out", out)
    kept = Path(f"{out}.parts") / "taps~0-1.nc"
    assert rc == 1 and f"could not write {out} (no space left on device)" in err and f"is kept in {kept}" in err, err
    with xr.open_dataset(kept) as ds:
        assert np.all(np.isfinite(ds["nu"].values)) and ds.sizes["tap"] == 2
