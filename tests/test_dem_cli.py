"""DEM scenes through the same front door: `taprelax simulate`, the realization file, resume."""
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from analysis.cli import main
from test_realization import assert_same_realization

ROOT = Path(__file__).resolve().parent.parent
SMALL = str(ROOT / "config" / "scenes" / "dem_small.yaml")
FAST = ["--set", "n_particles=72", "--set", "box={lx: 4.0, lz: 4.0}"]


def test_a_dem_scene_writes_the_same_observables_plus_its_diagnostics(tmp_path):
    out = tmp_path / "dem.nc"
    assert main(["simulate", SMALL, *FAST, "--taps", "1", "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        for v in ["nu", "nu_global", "height", "coordination", "wall_time", "dem_steps", "dem_dt",
                  "dem_kinetic_energy", "dem_max_overlap", "dem_sliding_fraction"]:
            assert ds[v].dims == ("tap",), v
        assert ds["n_bar"].dims == ("profile_tap", "y") and ds["position"].shape == (72, 3)
        assert ds.attrs["model"] == "dem" and ds.attrs["material__friction"] == 0.1
        assert np.all(ds["dem_max_overlap"].values[1:] < 0.01)   # taps: below 1 % of d even at K1 = 1e5
        assert ds["dem_max_overlap"].values[0] < 0.05             # the pour's impacts: below the instability limit
        assert 0.5 < ds["nu"].values[0] < 0.7
        assert ds["position"].values[:, 1].min() > 0.45            # centres above the floor (in d)


def test_dem_resume_equals_one_long_run_bit_for_bit(tmp_path):
    long, part = tmp_path / "long.nc", tmp_path / "part.nc"
    assert main(["simulate", SMALL, *FAST, "--taps", "2", "--seed", "1", "--out", str(long)]) == 0
    assert main(["simulate", SMALL, *FAST, "--taps", "1", "--seed", "1", "--out", str(part)]) == 0
    assert main(["simulate", SMALL, *FAST, "--taps", "2", "--seed", "1", "--out", str(part), "--resume"]) == 0
    assert_same_realization(long, part)


def test_a_dem_scene_refuses_an_unstable_time_step(tmp_path, capsys):
    out = tmp_path / "bad.nc"
    assert main(["simulate", SMALL, *FAST, "--set", "integrator.dt=1e-3", "--out", str(out)]) != 0
    err = capsys.readouterr().err
    assert "dt" in err and not out.exists()


def test_nu_against_time_within_taps_when_asked(tmp_path):
    out = tmp_path / "series.nc"
    assert main(["simulate", SMALL, *FAST, "--taps", "1", "--set", "record.nu_time_series=true",
                 "--set", "record.series_interval=0.02", "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        t = ds["series_time"].sel(tap=1).values
        t = t[~np.isnan(t)]
        assert ds["series_nu"].dims == ("tap", "sample") and ds["series_time"].attrs["units"] == "s"
        assert len(t) > 10 and np.all(np.diff(t) > 0)
        nu = ds["series_nu"].sel(tap=1).values[: len(t)]
        assert nu[-1] == pytest.approx(ds["nu"].sel(tap=1).item(), abs=0.02)
    plain = tmp_path / "plain.nc"
    assert main(["simulate", SMALL, *FAST, "--taps", "1", "--out", str(plain)]) == 0
    with xr.open_dataset(plain) as ds:
        assert "series_nu" not in ds                       # not asked for, not stored


def test_files_carry_only_what_the_scene_needs(tmp_path):
    """MC keeps no velocities; a frictionless DEM scene keeps no spin or tangential history."""
    frictionless, frictional = tmp_path / "mu0.nc", tmp_path / "mu.nc"
    assert main(["simulate", SMALL, *FAST, "--set", "material.friction=0", "--taps", "0", "--out", str(frictionless)]) == 0
    assert main(["simulate", SMALL, *FAST, "--taps", "0", "--out", str(frictional)]) == 0
    with xr.open_dataset(frictionless) as a, xr.open_dataset(frictional) as b:
        spin_and_history = {"checkpoint__dem_omg", "checkpoint__dem_trq", "checkpoint__dem_th", "checkpoint__dem_fth"}
        assert not spin_and_history & set(a.data_vars)
        assert spin_and_history <= set(b.data_vars)
        assert "snapshot_position" not in a           # no snapshot was asked for
    mc = tmp_path / "mc.nc"
    assert main(["simulate", str(ROOT / ".test/config/scenes/mc_tiny.yaml"), "--taps", "0", "--out", str(mc)]) == 0
    with xr.open_dataset(mc) as ds:
        assert [v for v in ds.data_vars if v.startswith("checkpoint__")] == ["checkpoint__position"]
