"""The output of a run is guarded: one run at a time, an unwritable folder refused
before simulating, a finished result never lost, a file of another realization never
removed, damaged and half-written files set aside and rebuilt."""
import os
from pathlib import Path

import pytest

from hostile_helpers import cli, scene  # noqa: F401 (fixtures)


# --- protect outputs: lock, writability, never lose a finished result ----------------------

def test_a_second_run_on_the_same_output_fails_at_once(capsys, tmp_path, scene):
    from analysis.store.files import locked
    out = tmp_path / "r.nc"
    with locked(out):                     # as a first run holds it while it simulates
        rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", out)
    assert rc == 1 and "being written by another run" in err and str(os.getpid()) in err
    assert not out.exists()
    assert cli(capsys, "simulate", scene, "--taps", "0", "--out", out)[0] == 0     # the lock went with its holder
    assert not list(tmp_path.glob(".r.nc*"))


def test_an_output_through_a_missing_folder_and_dotdot_is_checked_as_the_file_it_reaches(
        capsys, tmp_path, scene):
    """`new/../r.nc`: the write makes `new`, then lands on `r.nc`; so the checks look at
    `r.nc`.  Another seed's realization, a text file and a catalogued realization stay
    byte for byte; `new` is not even made."""
    from analysis.store.catalog import sha256
    r = tmp_path / "r.nc"
    assert cli(capsys, "simulate", scene, "--taps", "0", "--seed", "1", "--out", r)[0] == 0
    notes = tmp_path / "notes.txt"
    notes.write_text("x\n")
    digests = {f: sha256(f) for f in (r, notes)}
    through = tmp_path / "new" / ".."
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--seed", "2", "--out", through / "r.nc")
    assert rc == 2 and "seed 1, not 2" in err, err
    rc, err = cli(capsys, "combine", r, "--out", through / "notes.txt")
    assert rc == 2 and "refusing to overwrite" in err, err
    rc, err = cli(capsys, "pull", "--db", tmp_path / "none.sqlite", "--sweep", "s", "--out", through / "notes.txt")
    assert rc == 2
    assert {f: sha256(f) for f in digests} == digests
    assert not (tmp_path / "new").exists()
    rc, _ = cli(capsys, "simulate", scene, "--taps", "0", "--seed", "2", "--out", tmp_path / "new" / ".." / "s.nc")
    assert rc == 0 and (tmp_path / "s.nc").is_file()          # a new file: written where it points


def test_an_unwritable_output_folder_or_attribute_is_refused_before_simulating(capsys, tmp_path, scene, monkeypatch):
    from analysis.run.realization import Realization
    from analysis.store import realization
    ran = []
    monkeypatch.setattr(Realization, "run", lambda self, **k: ran.append(1))
    real_write = realization.write_realization

    def refuse_probe(ds, path):
        if ".probe." in Path(path).name:
            raise PermissionError(13, "Permission denied", str(path))
        return real_write(ds, path)
    monkeypatch.setattr(realization, "write_realization", refuse_probe)
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", tmp_path / "x.nc")
    assert rc == 2 and "cannot write" in err and not ran
    monkeypatch.setattr(realization, "write_realization", real_write)
    (tmp_path / "file").write_text("x")
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", tmp_path / "file" / "x.nc")
    assert rc == 2 and "not a directory" in err and not ran


def test_a_finished_result_whose_write_fails_is_kept_and_resume_writes_it(capsys, tmp_path, scene, monkeypatch):
    from analysis.store import realization
    out = tmp_path / "r.nc"
    real_write = realization.write_realization

    def disk_full(ds, path):
        if Path(path) == out:
            raise OSError(28, "No space left on device")
        return real_write(ds, path)
    monkeypatch.setattr(realization, "write_realization", disk_full)
    rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--out", out)
    assert rc == 1 and "is kept in" in err and "--resume" in err
    kept = Path(err.split("is kept in ")[1].split(" (")[0])
    assert kept.is_file() and kept.parent == tmp_path / "r.nc.parts"
    monkeypatch.setattr(realization, "write_realization", real_write)
    rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--out", out, "--resume")
    assert rc == 0 and out.is_file() and not kept.exists()
    import xarray as xr
    with xr.open_dataset(out) as ds:
        assert int(ds.attrs["taps_done"]) == 1 and ds.attrs["status"] == "complete"

def test_supersede_never_removes_a_file_that_is_not_of_this_realization(capsys, tmp_path, scene):
    other = tmp_path / "keep.yaml"
    other.write_text("precious: 1\n")
    rc, err = cli(capsys, "segment", scene, "--taps", "0", "--out", tmp_path / "r.nc", "--supersede", other,
                  "--supersede", scene)
    assert rc == 0 and other.read_text() == "precious: 1\n" and scene.is_file()
    assert "not continuing from (nor removing)" in err


def test_initial_path_on_a_device_or_directory_is_refused(capsys, tmp_path, scene):
    for path in (os.devnull, tmp_path):
        rc, err = cli(capsys, "simulate", scene, "--set", "initial.state=file", "--set", f"initial.path={path}",
                      "--out", tmp_path / "x.nc")
        assert rc == 2 and "initial.path" in err and "not a regular file" in err

# --- damaged, deleted and half-written files: set aside, rebuilt, never blocking --------------

def test_a_corrupt_start_from_part_is_set_aside_and_the_segment_runs_from_the_start(capsys, tmp_path, scene):
    from test_realization import assert_same_realization
    seg = tmp_path / "seg"
    first = seg / "taps~0-1.nc"
    assert cli(capsys, "simulate", scene, "--taps", "1", "--out", first)[0] == 0
    assert cli(capsys, "segment", scene, "--taps", "2", "--first-tap", "2", "--start-from", first,
               "--out", tmp_path / "reference.nc")[0] == 0
    first.write_bytes(first.read_bytes()[:2000])                    # truncated, as by a full disk
    rc, err = cli(capsys, "segment", scene, "--taps", "2", "--first-tap", "2", "--start-from", first,
                  "--out", seg / "taps~2-2.nc")
    assert rc == 0 and "set aside" in err and "taps~0-1.nc" in err, err
    assert not first.exists() and len(list(seg.glob("taps~0-1.nc.corrupt-*"))) == 1
    assert_same_realization(seg / "taps~2-2.nc", tmp_path / "reference.nc")     # bit for bit


def test_a_stale_temporary_file_is_removed_but_never_one_a_live_writer_holds(capsys, tmp_path, scene):
    from analysis.store.files import clean_stale_tmp, locked
    out = tmp_path / "r.nc"
    stale = tmp_path / ".r.nc.99999999.tmp.nc"                   # a writer killed mid-write
    stale.write_bytes(b"half a file")
    assert cli(capsys, "simulate", scene, "--taps", "0", "--out", out)[0] == 0
    assert out.is_file() and not stale.exists()                 # the next writer of r.nc removed it
    live, other = tmp_path / ".x.nc.123.tmp.nc", tmp_path / ".y.nc.456.tmp.nc"
    live.write_bytes(b"being written")
    other.write_bytes(b"left behind")
    with locked(tmp_path / "x.nc"):                            # x.nc's writer is alive
        assert clean_stale_tmp(tmp_path) == [other]
    assert live.exists() and not other.exists()


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_a_lock_left_by_a_killed_run_does_not_block_the_next(capsys, tmp_path, scene, sig):
    import signal
    import subprocess
    import sys
    import time
    import shutil
    import xarray as xr
    from analysis.run.chain import parts_dir
    from analysis.store.files import lock_path
    out = tmp_path / "r.nc"
    proc = subprocess.Popen([sys.executable, "-m", "analysis.cli", "simulate", str(scene), "--taps", "100000",
                             "--out", str(out), "--catalog", str(tmp_path / "catalog.sqlite")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not lock_path(out).exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    assert lock_path(out).exists(), proc.communicate()
    time.sleep(1.0)
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=60)
    assert "Traceback" not in err
    if sig == "SIGTERM":              # unwinds: one line, its lock file removed, the catalog says why
        from analysis.store.catalog import Catalog
        assert proc.returncode == 143 and "SIGTERM" in err and not lock_path(out).exists(), err
        assert "SIGTERM" in Catalog(tmp_path / "catalog.sqlite").realizations()["reason"][0]
        # the taps done before the signal are kept as a part for --resume, and the message says so
        parts = list(parts_dir(out).glob("*.nc"))
        assert ("are kept in" in err) == bool(parts), err
        for p in parts:
            with xr.open_dataset(p) as ds:
                assert ds.attrs["status"] == "partial"
        shutil.rmtree(parts_dir(out), ignore_errors=True)      # what the message offers: start afresh
    assert not out.exists()
    assert cli(capsys, "simulate", scene, "--taps", "0", "--out", out)[0] == 0     # not blocked
    assert not lock_path(out).exists()
