"""What a run continues from, and scenes that cannot give a result: a checkpoint is checked
as strictly as a bed, a file's data are checked against the checksum it recorded, parts of
other realizations or with gaps are refused naming the file, a segment short of its
realization's last tap is partial, and a scene without a bulk region or a bed no settle
can bring down is refused; every settle stopping at its budget is flagged."""
import shutil

import numpy as np
import pytest
import xarray as xr

from analysis.config.scene import SceneError, load
from hostile_helpers import DEM_SMALL, MC_TINY, cli, write_config


def _run(tmp_path, name, *args, taps=1, seed=0):
    from analysis.cli import main
    out = tmp_path / name
    assert main(["simulate", str(MC_TINY), "--taps", str(taps), "--seed", str(seed), "--out", str(out), *args]) == 0
    return out


@pytest.fixture(scope="module")
def one_tap(tmp_path_factory):
    """A realization of mc_tiny with taps 0..1."""
    return _run(tmp_path_factory.mktemp("one"), "r.nc")


def _edited(src, dst, edit, keep_checksum=False):
    """A copy of the realization `src` at `dst` with its dataset changed by edit(ds) (which may
    return a new dataset); without keep_checksum its recorded checksum is dropped, as in a
    file of another writer."""
    with xr.open_dataset(src) as ds:
        ds = ds.load()
    ds = edit(ds) or ds
    if not keep_checksum:
        ds.attrs.pop("data_sha256", None)
    ds.to_netcdf(dst)
    return dst


def _resume(capsys, path, taps=2):
    return cli(capsys, "simulate", MC_TINY, "--taps", taps, "--out", path, "--resume")


# --- a checkpoint is checked as strictly as a bed -------------------------------

def _two_at_one_place(ds):
    ds["checkpoint__position"].values[1] = ds["checkpoint__position"].values[0]


def _one_below_the_floor(ds):
    ds["checkpoint__position"].values[0, 1] = -4.25


@pytest.mark.parametrize("edit,words", [(_two_at_one_place, ["overlapping", "closest centres 0.000000"]),
                                        (_one_below_the_floor, ["lowest centre -4.25"])])
def test_resume_refuses_a_checkpoint_that_is_no_bed(tmp_path, capsys, one_tap, edit, words):
    path = _edited(one_tap, tmp_path / "r.nc", edit)
    before = path.read_bytes()
    rc, err = _resume(capsys, path)
    assert rc == 2 and str(path) in err and "checkpoint" in err and all(w in err for w in words), err
    assert path.read_bytes() == before


def test_start_from_and_combine_refuse_a_checkpoint_that_is_no_bed(tmp_path, capsys, one_tap):
    bad = _edited(one_tap, tmp_path / "taps~0-1.nc", _two_at_one_place)
    seg = tmp_path / "taps~2-2.nc"
    rc, err = cli(capsys, "segment", MC_TINY, "--taps", 2, "--first-tap", 2, "--start-from", bad, "--out", seg)
    assert rc == 2 and "--start-from" in err and str(bad) in err and "overlapping" in err and not seg.exists()
    rc, err = cli(capsys, "combine", bad, "--out", tmp_path / "c.nc")
    assert rc == 2 and str(bad) in err and "overlapping" in err and not (tmp_path / "c.nc").exists()


@pytest.mark.parametrize("edit,words", [
    (lambda ds: ds.drop_vars("checkpoint__position"), ["lacks", "checkpoint__position"]),
    (lambda ds: ds["checkpoint__position"].values.__setitem__((3, 0), np.nan), ["checkpoint__position", "not finite"]),
])
def test_a_checkpoint_without_its_positions_or_with_nan_is_refused_naming_the_variable(
        tmp_path, capsys, one_tap, edit, words):
    path = _edited(one_tap, tmp_path / "r.nc", edit)
    rc, err = _resume(capsys, path)
    assert rc == 2 and str(path) in err and all(w in err for w in words), err
    assert "internal error" not in err and "friction" not in err


def test_a_dem_checkpoint_missing_a_variable_or_holding_nan_is_named():
    from analysis.config.build import dem_params, state_problem
    from analysis.config.scene import Scene
    from simcore.dem import DEMSimulation
    from simcore.packings import fcc_crystal
    scene = Scene.load(DEM_SMALL, ["n_particles=72", "box={lx: 4.0, lz: 4.0}"])
    sim = DEMSimulation(dem_params(scene))
    good = sim.checkpoint()
    good["dem_pos"] = fcc_crystal(4, 4, 5)[:72] * float(scene.material.diameter)
    assert state_problem(good, scene, sim) is None and state_problem(good, scene) is None
    lacking = {k: v for k, v in good.items() if k != "dem_th"}
    assert "lacks the checkpoint variable checkpoint__dem_th" in state_problem(lacking, scene, sim)
    nan = dict(good, dem_vel=np.full_like(good["dem_vel"], np.nan))
    assert "checkpoint__dem_vel holding values that are not finite" in state_problem(nan, scene, sim)
    short = dict(good, dem_omg=good["dem_omg"][:5])
    assert "checkpoint__dem_omg of shape (5, 3)" in state_problem(short, scene, sim)
    below = dict(good, dem_pos=good["dem_pos"] - [0.0, 4.25 * float(scene.material.diameter), 0.0])
    assert "below the floor" in state_problem(below, scene, sim)


# --- the checksum of a file's data ------------------------------------------------

def test_every_file_records_the_checksum_of_its_data(one_tap):
    from analysis.store.realization import data_checksum, open_realization
    ds = open_realization(one_tap)
    assert ds.attrs["data_sha256"] == data_checksum(ds) and len(ds.attrs["data_sha256"]) == 64


@pytest.mark.parametrize("variable", ["nu", "checkpoint__position"])
def test_a_file_changed_by_hand_is_refused_not_continued(tmp_path, capsys, one_tap, variable):
    def bump(ds):
        ds[variable].values.flat[1] += 0.01
    path = _edited(one_tap, tmp_path / "r.nc", bump, keep_checksum=True)
    rc, err = _resume(capsys, path)
    assert rc == 2 and str(path) in err and "do not match its recorded checksum" in err, err
    rc, err = cli(capsys, "combine", path, "--out", tmp_path / "c.nc")
    assert rc == 2 and "recorded checksum" in err and not (tmp_path / "c.nc").exists()
    out = tmp_path / "bed.nc"
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", 1, "--set", "initial.state=file",
                  "--set", f"initial.path={path}", "--out", out)
    assert rc == 2 and "initial.path" in err and "recorded checksum" in err and not out.exists()


def test_a_file_without_a_checksum_is_continued(tmp_path, capsys, one_tap):
    path = _edited(one_tap, tmp_path / "r.nc", lambda ds: None)     # as written before the checksum
    rc, err = _resume(capsys, path)
    assert rc == 0, err
    with xr.open_dataset(path) as ds:
        assert ds.attrs["status"] == "complete" and "data_sha256" in ds.attrs


# --- combine: gaps and foreign parts ------------------------------------------------

@pytest.fixture(scope="module")
def segments(tmp_path_factory):
    """Segments taps 0..1, 2..3 and 4..5 of one realization of 5 taps (the workflow's chain)."""
    from analysis.cli import main
    folder = tmp_path_factory.mktemp("seg")
    paths, start = [], None
    for first, last in ((0, 1), (2, 3), (4, 5)):
        out = folder / f"taps~{first}-{last}.nc"
        args = ["segment", str(MC_TINY), "--taps", str(last), "--realization-taps", "5", "--out", str(out)]
        if first:
            args += ["--first-tap", str(first), "--start-from", str(start)]
        assert main(args) == 0
        paths.append(out)
        start = out
    return paths


def test_combine_refuses_a_gap_naming_the_missing_taps(tmp_path, capsys, segments):
    a, _, c = segments
    rc, err = cli(capsys, "combine", a, c, "--out", tmp_path / "r.nc")
    assert rc == 2 and "not contiguous" in err and "taps 2..3 are missing" in err and str(c) in err, err
    rc, err = cli(capsys, "combine", segments[1], segments[2], "--out", tmp_path / "r.nc")
    assert rc == 2 and "taps 0..1 are missing" in err, err


def test_combine_refuses_another_seeds_or_scenes_part(tmp_path, capsys, segments):
    other_seed = _run(tmp_path, "seed1.nc", "--set", "tap.gamma=0.25", taps=3, seed=1)
    rc, err = cli(capsys, "combine", segments[0], other_seed, "--out", tmp_path / "r.nc")
    assert rc == 2 and str(other_seed) in err and "seed 1, not 0" in err, err
    other_scene = _run(tmp_path, "gamma.nc", "--set", "tap.gamma=0.3", taps=3)
    rc, err = cli(capsys, "combine", segments[0], other_scene, "--out", tmp_path / "r.nc")
    assert rc == 2 and str(other_scene) in err and "different scene" in err and "internal error" not in err, err


# --- segments short of the realization are partial ------------------------------------

def test_a_segment_short_of_its_realization_is_partial_and_so_is_a_prefix_combined(tmp_path, capsys, segments):
    with xr.open_dataset(segments[0]) as ds:
        assert ds.attrs["status"] == "partial" and ds.attrs["taps_requested"] == 5
    rc, _ = cli(capsys, "combine", *segments[:2], "--out", tmp_path / "prefix.nc")
    assert rc == 0
    with xr.open_dataset(tmp_path / "prefix.nc") as ds:
        assert ds.attrs["status"] == "partial" and ds.attrs["taps_done"] == 3
    rc, _ = cli(capsys, "combine", *segments, "--out", tmp_path / "whole.nc")
    assert rc == 0
    with xr.open_dataset(tmp_path / "whole.nc") as ds, xr.open_dataset(segments[2]) as last:
        assert ds.attrs["status"] == "complete" and ds.attrs["taps_done"] == 5
        assert last.attrs["status"] == "complete"


# --- scenes that cannot give a result ---------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 41])
def test_a_bed_too_thin_for_a_bulk_region_is_refused_stating_the_rule(tmp_path, capsys, n):
    out = tmp_path / "r.nc"
    rc, err = cli(capsys, "simulate", MC_TINY, "--set", f"n_particles={n}", "--out", out)
    assert rc == 2 and "n_particles" in err and "bulk region" in err and "n_particles >= 42" in err, err
    assert not out.exists()


def test_the_smallest_bed_the_rule_admits_gives_a_bulk_nu(tmp_path):
    out = _run(tmp_path, "r.nc", "--set", "n_particles=42")
    with xr.open_dataset(out) as ds:
        assert np.isfinite(ds["nu"]).all()


def test_a_sweep_over_n_particles_with_too_small_a_bed_is_refused_at_load(tmp_path):
    from analysis.config.sweep import load_config
    path = write_config(tmp_path, {"sweeps": {"s": {"scene": str(MC_TINY), "seeds": 1, "taps": 1,
                                                     "sweep": {"n_particles": [2, 72]}}}})
    with pytest.raises(SceneError, match="bulk region"):
        load_config(path)


def test_a_bed_with_a_sphere_no_settle_can_bring_down_is_refused(tmp_path, capsys, one_tap):
    def high(ds):
        ds["position"].values[5, 1] = 1e6
    bed = _edited(one_tap, tmp_path / "high.nc", high)
    out = tmp_path / "r.nc"
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", 2, "--set", "initial.state=file",
                  "--set", f"initial.path={bed}", "--out", out)
    assert rc == 2 and "initial.path" in err and "y = 1e+06 d" in err and "budget" in err, err
    assert not out.exists()


def test_a_realization_whose_every_settle_hit_its_budget_is_flagged(tmp_path, capsys):
    from analysis.store.catalog import Catalog
    out, db = tmp_path / "r.nc", tmp_path / "catalog.sqlite"
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", 2, "--set", "settle.max_steps_per_particle=1",
                  "--out", out, "--catalog", db)
    assert rc == 0 and "warning" in err and "step budget" in err, err
    with xr.open_dataset(out) as ds:
        assert (ds["mc_budget_hit"].values == 1).all() and "taps 0..2" in ds.attrs["warning"]
    row = Catalog(db).realizations(columns=["status", "reason"]).iloc[0]
    assert row["status"] == "complete" and "step budget" in row["reason"]


def test_an_ordinary_run_has_no_warning(one_tap):
    with xr.open_dataset(one_tap) as ds:
        assert "warning" not in ds.attrs and (ds["mc_budget_hit"].values == 0).all()


def test_copying_a_file_keeps_it_valid(tmp_path, capsys, one_tap):
    copy = tmp_path / "copy.nc"
    shutil.copy(one_tap, copy)
    rc, err = _resume(capsys, copy)
    assert rc == 0, err
