"""Faults in the write windows of a run lose nothing: a failed or impossible write names
its real cause."""
import errno
import os
from pathlib import Path

import numpy as np
import xarray as xr

from hostile_helpers import MC_TINY, cli, scene  # noqa: F401 (fixtures)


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
