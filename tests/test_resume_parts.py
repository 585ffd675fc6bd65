"""Resuming from many saved parts: only the last part, whose state is continued, is opened
before the run goes on; the others are read once, cheaply, when the output is combined,
checked there against their checksums, and a damaged one is set aside, never trusted (its
taps run again from the part before it); the result is bit for bit one uninterrupted run."""
import shutil
from pathlib import Path

import pytest
import xarray as xr

from analysis.config.scene import load
from hostile_helpers import MC_TINY, cli
from test_realization import assert_same_realization

TAPS = 14


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """(uninterrupted run of taps 0..TAPS, parts folder of a run of taps 0..10 saved after every tap)."""
    from analysis.run.realization import Realization, simulate
    tmp = tmp_path_factory.mktemp("parts")
    scene = load(str(MC_TINY))
    long = tmp / "long.nc"
    simulate(dict(scene, seed=3, taps=TAPS), 3, TAPS, long)
    r = Realization(dict(scene, seed=3, taps=10), 3, 10, tmp / "r.nc")
    r.run(checkpoint_seconds=0.0)
    r.save_part()
    return long, tmp / "r.nc.parts"


def _copy(saved, tmp_path):
    out = tmp_path / "r.nc"
    shutil.copytree(saved[1], f"{out}.parts")
    return out


def _names(out):
    return sorted(p.name for p in Path(f"{out}.parts").glob("taps~*.nc"))


def test_a_resume_opens_only_the_last_part_and_equals_one_run(saved, tmp_path, capsys, monkeypatch):
    out = _copy(saved, tmp_path)
    parts = _names(out)
    assert len(parts) == 10 and "taps~10-10.nc" in parts
    opened, real = [], xr.open_dataset

    def counted(path, *args, **kwargs):
        opened.append(Path(path).name)
        return real(path, *args, **kwargs)
    monkeypatch.setattr(xr, "open_dataset", counted)
    assert cli(capsys, "simulate", MC_TINY, "--seed", 3, "--taps", TAPS, "--out", out, "--resume")[0] == 0
    monkeypatch.undo()
    assert set(opened) == {"taps~10-10.nc"}, opened
    assert not Path(f"{out}.parts").exists()
    assert_same_realization(saved[0], out)


def test_all_taps_saved_as_parts_combine_to_the_run_they_were_saved_by(saved, tmp_path, capsys):
    """Nothing left to run (a run killed after its last save): the output is the parts alone."""
    from analysis.run.realization import simulate
    out = _copy(saved, tmp_path)
    short = tmp_path / "short.nc"
    simulate(dict(load(str(MC_TINY)), seed=3, taps=10), 3, 10, short)
    assert cli(capsys, "simulate", MC_TINY, "--seed", 3, "--taps", 10, "--out", out, "--resume")[0] == 0
    assert_same_realization(short, out)


@pytest.mark.parametrize("damage", ["edited", "truncated", "foreign"])
def test_a_damaged_earlier_part_is_set_aside_at_the_combine_and_its_taps_run_again(saved, tmp_path, capsys, damage):
    out = _copy(saved, tmp_path)
    bad = Path(f"{out}.parts") / "taps~4-4.nc"
    if damage == "edited":            # its recorded checksum kept: only the checksum tells
        with xr.open_dataset(bad) as ds:
            ds = ds.load()
        ds["nu"].values[0] += 1e-3
        bad.unlink()
        ds.to_netcdf(bad)
    elif damage == "truncated":
        bad.write_bytes(bad.read_bytes()[:300])
    else:                             # another seed's part of the same taps
        from analysis.run.realization import Realization
        from analysis.store.realization import write_realization
        r = Realization(dict(load(str(MC_TINY)), seed=4, taps=10), 4, 4, tmp_path / "other.nc")
        r.run(checkpoint_seconds=float("inf"))
        write_realization(r.dataset(since=4), bad)
    rc, err = cli(capsys, "simulate", MC_TINY, "--seed", 3, "--taps", TAPS, "--out", out, "--resume")
    assert rc == 0 and f"taprelax: warning: {bad} " in err and "set aside as taps~4-4.nc.corrupt-" in err, err
    assert f"not continuing from {bad}: its taps and the later ones run again" in err, err
    assert list(bad.parent.glob("taps~4-4.nc.corrupt-*")) and not bad.exists()     # set aside, not deleted
    assert [p.name for p in bad.parent.iterdir() if ".corrupt-" not in p.name] == []  # every other part removed
    assert_same_realization(saved[0], out)
