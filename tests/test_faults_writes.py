"""Faults in the write windows of a run lose nothing: a progress save that fails costs only
itself; SIGINT and SIGTERM during the final write, a progress save or the save made on
an interrupt wait for the write; and a failed or impossible write names its real cause."""
import errno
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import analysis
from hostile_helpers import MC_TINY, cli, scene  # noqa: F401 (fixtures)

TREE = Path(analysis.__file__).resolve().parent.parent      # the tree under test: the driver imports it

# Runs `taprelax ARGS` in a fresh process that sends itself the signals of
# $TAPRELAX_TEST_SIGNALS, one after the other, at set moments: when tap K draws its random
# numbers ({"at": "tap", "match": K}) or when a netCDF file whose (temporary) name starts
# with MATCH begins to be written ({"at": "write", "match": MATCH}).  After each signal the
# process sleeps 0.2 s where it is, so the signal lands inside that window, not near it.
DRIVER = r"""
import json, os, signal, sys, time
import xarray as xr
import analysis.run.realization as run
steps = json.loads(os.environ["TAPRELAX_TEST_SIGNALS"])
def fire(at, key):
    if steps and steps[0]["at"] == at and (key == steps[0]["match"] if at == "tap" else
                                           str(key).startswith(steps[0]["match"])):
        os.kill(os.getpid(), getattr(signal, steps.pop(0)["signal"]))
        time.sleep(0.2)
real_rng, real_write = run.stage_rng, xr.Dataset.to_netcdf
def stage_rng(seed, k):
    fire("tap", k)
    return real_rng(seed, k)
def to_netcdf(self, path, *args, **kwargs):
    fire("write", os.path.basename(str(path)))
    return real_write(self, path, *args, **kwargs)
run.stage_rng, xr.Dataset.to_netcdf = stage_rng, to_netcdf
from analysis.cli import main
sys.exit(main(sys.argv[1:]))
"""


def signalled(out, taps, steps, *extra):
    """Run mc_tiny to `taps` into `out` in a process that signals itself at `steps`: (rc, stderr)."""
    env = dict(os.environ, TAPRELAX_TEST_SIGNALS=json.dumps(steps))
    proc = subprocess.run([sys.executable, "-c", DRIVER, "simulate", str(MC_TINY), "--taps", str(taps),
                           "--out", str(out), *extra], cwd=TREE, env=env, capture_output=True, text=True,
                          timeout=120)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert not steps or proc.returncode != 0, proc.stderr
    return proc.returncode, proc.stderr


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """mc_tiny to tap 5 in one run: what every interrupted and resumed run must equal."""
    from analysis.cli import main
    out = tmp_path_factory.mktemp("whole") / "r.nc"
    assert main(["simulate", str(MC_TINY), "--taps", "5", "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        return ds["nu"].values.copy()


def resumed_to_5(capsys, out, uninterrupted):
    """--resume continues what was kept to tap 5, and its nu is the uninterrupted run's, bit for bit."""
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", "5", "--out", out, "--resume")
    assert rc == 0, err
    with xr.open_dataset(out) as ds:
        assert ds.attrs["status"] == "complete" and ds["nu"].values.tobytes() == uninterrupted.tobytes()
    assert not Path(f"{out}.parts").exists()


def parts_of(out):
    return sorted(p.name for p in Path(f"{out}.parts").glob("*.nc"))


# --- signals in the write windows -------------------------------------------------------------

@pytest.mark.parametrize("sig, rc", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_during_the_final_write_waits_for_it(capsys, tmp_path, uninterrupted, sig, rc):
    from analysis.store.catalog import Catalog
    out, db = tmp_path / "r.nc", tmp_path / "catalog.sqlite"
    code, err = signalled(out, 3, [{"at": "write", "match": ".r.nc.", "signal": sig}],
                          "--checkpoint-seconds", "inf", "--catalog", db)
    assert code == rc, err
    assert list(Catalog(db).realizations()["status"]) == ["complete"]      # as the file is
    assert f"{out} is written (taps 0..3, status complete)" in err and "nothing to rerun" in err, err
    assert "saved progress" not in err and "--resume" not in err, err
    with xr.open_dataset(out) as ds:
        assert ds.attrs["status"] == "complete" and ds.sizes["tap"] == 4
        assert ds["nu"].values.tobytes() == uninterrupted[:4].tobytes()
    assert not Path(f"{out}.parts").exists() and not list(tmp_path.glob(".r.nc*"))
    resumed_to_5(capsys, out, uninterrupted)


@pytest.mark.parametrize("second", ["SIGTERM", "SIGINT"])
def test_a_second_signal_during_the_save_on_an_interrupt_waits_for_it(capsys, tmp_path, uninterrupted, second):
    """SIGTERM in tap 3 saves taps 0..2; a second signal in the middle of that save is ignored
    until the part is in place, and the message names it."""
    out = tmp_path / "r.nc"
    code, err = signalled(out, 5, [{"at": "tap", "match": 3, "signal": "SIGTERM"},
                                   {"at": "write", "match": ".taps~0-2.nc.", "signal": second}],
                          "--checkpoint-seconds", "inf")
    assert code == 143, err
    assert parts_of(out) == ["taps~0-2.nc"] and not out.exists()
    assert f"the completed taps 0..2 are kept in {out}.parts/ (continue with --resume)" in err, err
    assert "saved progress" not in err, err
    resumed_to_5(capsys, out, uninterrupted)


def test_a_sigterm_during_a_progress_save_keeps_the_taps_being_saved(capsys, tmp_path, uninterrupted):
    out = tmp_path / "r.nc"
    code, err = signalled(out, 5, [{"at": "write", "match": ".taps~0-1.nc.", "signal": "SIGTERM"}],
                          "--checkpoint-seconds", "0")
    assert code == 143, err
    assert parts_of(out) == ["taps~0-1.nc"] and "the completed taps 0..1 are kept in" in err, err
    with xr.open_dataset(Path(f"{out}.parts") / "taps~0-1.nc") as ds:
        assert ds.attrs["status"] == "partial" and ds["nu"].values.tobytes() == uninterrupted[:2].tobytes()
    resumed_to_5(capsys, out, uninterrupted)


def test_an_interrupt_before_any_tap_is_kept_says_so(tmp_path):
    """A SIGTERM while the bed is poured (tap 0) keeps nothing, and the message does not
    offer saved progress to continue."""
    out = tmp_path / "r.nc"
    code, err = signalled(out, 3, [{"at": "tap", "match": 0, "signal": "SIGTERM"}])
    assert code == 143, err
    assert "no completed tap is kept" in err and "rerun the same command" in err, err
    assert "--resume" not in err and "saved progress" not in err, err
    assert not out.exists() and not parts_of(out)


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


@pytest.mark.parametrize("command", [["combine", "part.nc"], ["pull", "--sweep", "s"]])
def test_combine_and_pull_refuse_an_out_they_could_not_name(capsys, tmp_path, command):
    """The same name rules for the files combine and pull write, before they read anything."""
    limit = os.pathconf(tmp_path, "PC_NAME_MAX")
    for out, words in ((tmp_path / ("a" * (limit - 3) + ".nc"), f"is a name of {limit} bytes"),
                       (tmp_path / os.fsdecode(b"\xff.nc"), "not valid UTF-8")):
        rc, err = cli(capsys, *command, "--out", out)
        assert rc == 2 and words in err and len(err.strip().splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []
