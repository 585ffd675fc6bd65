"""Work-precision studies (analysis/workprecision/) on tiny inputs."""
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from analysis import workprecision as wp
from analysis.config.scene import load, read_yaml

ROOT = Path(__file__).resolve().parent.parent
MC_TINY = str(ROOT / ".test" / "config" / "scenes" / "mc_tiny.yaml")
DEM_SMALL = str(ROOT / "config" / "scenes" / "dem_small.yaml")
PHASES = wp.CollisionSetup(phases=tuple((np.arange(8) + 0.5) / 8))


def test_head_on_restitution_converges_at_second_order_for_velocity_verlet():
    ds = wp.dem_collisions([25, 50, 100, 200], PHASES, n_ref=3200, fit_n_min=25,
                           cases=("head_on_sphere_sphere", "head_on_sphere_floor"), repeats=1)
    for case in ds.case.values:
        assert ds.order.sel(case=case, quantity="restitution") == pytest.approx(2.0, abs=0.6)
        assert ds.reference.sel(case=case, quantity="restitution") == "analytic"
    # the default n = 25 keeps e within 1e-3, at every entry phase
    assert float(ds.error.sel(quantity="restitution", n=25).max()) < 1e-3
    assert ds.error.attrs["units"] == "1" and ds.wall_time.attrs["units"] == "s"
    assert np.isnan(ds.error.sel(quantity="tangential_velocity")).all()      # none in a head-on impact


def test_oblique_floor_impact_converges_to_the_rigid_body_sliding_limit():
    ds = wp.dem_collisions([25, 50, 100], PHASES, n_ref=800, fit_n_min=25,
                           cases=("oblique_sphere_floor",), repeats=1)
    dev = ds.rigid_body_deviation.sel(case="oblique_sphere_floor")
    assert abs(float(dev.sel(quantity="tangential_velocity"))) < 1e-3
    assert abs(float(dev.sel(quantity="angular_velocity"))) < 1e-3
    assert str(ds.reference.sel(case="oblique_sphere_floor", quantity="angular_velocity").values) == "fine_dt_n800"
    assert (ds.error.sel(quantity="tangential_velocity").diff("n") < 0).all()


def test_convergence_order_of_a_power_law_and_its_round_off_floor():
    dt = 1.0 / np.array([10, 20, 40, 80, 160])
    assert wp.convergence_order(dt, 3 * dt ** 2) == pytest.approx(2.0)
    assert np.isnan(wp.convergence_order(dt, np.full(5, 1e-16)))


def test_default_criterion_picks_the_least_n_meeting_it():
    n = np.array([10, 20, 25, 50])
    err = np.array([5e-3, 1.2e-3, 8e-4, 2e-4])
    col = xr.Dataset({"error": (("case", "quantity", "n"), np.broadcast_to(err, (1, 1, 4)).copy()),
                      "wall_time": (("case", "n"), np.ones((1, 4)))},
                     coords={"case": ["head_on_sphere_sphere"], "quantity": ["restitution"], "n": n})
    check = wp.defaults_check(col, None, default_n=25)
    assert check.attrs["least_n_meeting"] == 25 and check.attrs["default_meets"] == 1
    assert list(check.restitution_ok.values) == [0, 0, 1, 1]


def test_mc_bias_table_has_the_right_shape_and_the_strict_criterion_runs_longer():
    sc = load(MC_TINY)
    ds = wp.mc_settling(sc, [1e-2, 1e-3], [289.35], seeds=(0, 1), taps=1)
    assert ds.nu.dims == ("monitor", "tolerance", "check_interval", "seed", "stage")
    assert ds.nu.shape == (2, 2, 1, 2, 2) and ds.bias.shape == (2, 2, 1, 2)
    assert list(ds.monitor.values) == ["nu", "nu_and_height"]
    # the pour draws the same stream: a stricter rule continues the same settle further
    assert (ds.steps_strict.sel(stage=0) >= ds.steps.sel(stage=0).max(["monitor", "tolerance"])).all()
    assert float(ds.wall_time_strict.sum()) > float(ds.wall_time.sel(tolerance=1e-2).sum()) / 2
    assert np.isfinite(ds.bias).all() and ds.bias.attrs["units"] == "1"


def test_mc_ensemble_standard_error_and_sigma_against_realizations():
    sc = load(MC_TINY)
    ds = wp.mc_ensemble(sc, range(4), taps=1, subsets=20)
    assert list(ds.M.values) == [2, 3, 4]
    assert (ds.cpu_time.diff("M") > 0).all()
    last = ds.standard_error.sel(stage=1)
    assert float(last.sel(M=4)) < float(last.sel(M=2))
    # a 72-sphere bed spreads by far more than 0.001: the sigma test cannot be met at any M
    assert float(ds.spread.sel(stage=1)) > 1e-3 and np.isinf(ds.m_needed.sel(stage=1))


def test_a_tiny_config_writes_every_table_and_figure(tmp_path):
    cfg = read_yaml((ROOT / "config" / "workprecision.yaml").read_text())["workprecision"]
    cfg["collisions"].update(n_values=[10, 25, 50], n_ref=200, phases=2, repeats=1, fit_n_min=10)
    cfg["bed"].update(set={"n_particles": 48, "box.lx": 4.0, "box.lz": 4.0, "drive.relax_time": 0.05,
                           "drive.relax_max": 0.05, "pour.ke_threshold": 1e-6},
                      n_values=[15, 25], seeds=[0], taps=1)
    cfg["mc"].update(scene=MC_TINY, tolerances=[1e-2], check_intervals_per_particle=[289.35], seeds=[0, 1],
                     taps=1, delta0_values=[0.1], adapt_factors=[0.995],
                     strict={"tolerance": 1e-3, "check_per_particle": 289.35, "consecutive": 3})
    cfg["ensemble"].update(scene=MC_TINY, realizations=3, taps=1)
    res = wp.run_all(cfg, load)
    wp.write_outputs(res, tmp_path)
    for p in wp.output_paths(tmp_path):
        assert p.exists() and p.stat().st_size > 0, p
    assert not list(tmp_path.glob(".*tmp*"))
    with xr.open_dataset(tmp_path / "dem_collisions.nc") as ds:
        assert ds["error"].attrs["units"] == "1" and "long_name" in ds["wall_time"].attrs
    summary = read_yaml((tmp_path / "summary.yaml").read_text())
    assert summary["default_n"] == 25 and "mc_reference_criterion_bias" in summary


def test_the_default_config_matches_its_schema():
    import jsonschema
    cfg = read_yaml((ROOT / "config" / "workprecision.yaml").read_text())
    jsonschema.validate(cfg, read_yaml((ROOT / "analysis" / "config" / "schemas" / "workprecision.schema.yaml").read_text()))
