"""Stiff and extreme cases (docs/EXTREMES.md lists each case and its outcome).

Each case either works with a measured, stated error, or is refused up front with a
message naming the parameter and the bound.  Refusals of scenes go through the CLI
(analysis.cli.main), so the user-facing message and exit code are what is tested.
Every test runs under an alarm: no case may hang.
"""
import math
import signal
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from analysis.cli import main
from analysis.workprecision import CollisionSetup, collision_outcome
from simcore import mc
from simcore.dem import kernels as K
from simcore.dem import (DEMInstability, DEMParams, DEMSimulation, DEMTimestepError, Drive, Integrator,
                         Material, choose_dt, collision_time)
from simcore.observables import ObservationParams, observe
from simcore.packings import fcc_crystal, random_placement
from simcore.rng import stage_rng

from dem_helpers import small_sim

ROOT = Path(__file__).resolve().parent.parent
MC_TINY = str(ROOT / ".test" / "config" / "scenes" / "mc_tiny.yaml")
DEM_SMALL = str(ROOT / "config" / "scenes" / "dem_small.yaml")
PHASES = (0.1, 0.3, 0.5, 0.7, 0.9)
DEADLINE_S = 40


@pytest.fixture(autouse=True)
def deadline():
    def expired(signum, frame):
        raise TimeoutError(f"extreme case ran past {DEADLINE_S} s")
    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(DEADLINE_S)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def worst_restitution_error(case, n, **setup):
    s = CollisionSetup(**setup)
    return max(abs(collision_outcome(case, n, s, phase=p, repeats=1)["restitution"] - s.restitution)
               for p in PHASES)


def run_cli(tmp_path, scene, *sets, taps=1, name="out.nc"):
    out = tmp_path / name
    args = ["simulate", scene, "--taps", str(taps), "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    return main(args), out


def crystal_bed(layers=3, mu=0.1, k1=1.0e5, drive=None):
    """A 4 x 4 x layers fcc crystal settled on the floor (the DEM crystal start)."""
    p = DEMParams(n=16 * layers, lx=4.0, lz=4.0, material=Material(friction=mu, k1=k1),
                  initial="crystal", drive=drive or Drive())
    sim = DEMSimulation(p)
    sim.prepare(stage_rng(0, 0))
    return sim


# --- DEM: springs, restitution, friction -----------------------------------------

def test_very_stiff_springs_keep_e_and_the_automatic_dt_follows_the_collision_time():
    soft, stiff = Material(k1=1.0e5), Material(k1=1.0e8)
    dt_soft, dt_stiff = choose_dt(soft, Integrator()), choose_dt(stiff, Integrator())
    assert dt_stiff == pytest.approx(collision_time(stiff, 0.5 * stiff.mass) / 25, rel=1e-12)
    assert dt_soft / dt_stiff == pytest.approx(math.sqrt(1000.0), rel=1e-12)     # t_c ~ K1^(-1/2)
    for case in ("head_on_sphere_sphere", "head_on_sphere_floor"):
        # collision_outcome runs at dt = t_c/25, the automatic dt
        assert worst_restitution_error(case, 25, k1=1.0e8, friction=0.0) < 1e-3


def test_restitution_near_zero_works_with_the_automatic_dt():
    mat = Material(restitution=0.05, friction=0.0)
    dt = choose_dt(mat, Integrator())
    n = collision_time(mat, 0.5 * mat.mass) / dt
    assert worst_restitution_error("head_on_sphere_sphere", n, restitution=0.05, friction=0.0) < 1e-3


def test_restitution_near_zero_resolves_the_unloading_spring():
    mat = Material(restitution=0.05, friction=0.0)           # K2 = 400 K1
    t_c = collision_time(mat, 0.5 * mat.mass)
    assert choose_dt(mat, Integrator()) < t_c / 100          # set by K2, not by t_c / 25
    assert choose_dt(Material(), Integrator()) == pytest.approx(
        collision_time(Material(), 0.5 * Material().mass) / 25, rel=1e-12)   # e = 0.9: n decides
    for case in ("head_on_sphere_sphere", "head_on_sphere_floor"):
        assert worst_restitution_error(case, 100, restitution=0.05, friction=0.0) < 1e-3   # 4.6e-4, 1.8e-4


def test_elastic_collisions_conserve_energy():
    s = CollisionSetup(restitution=1.0, friction=0.0)
    for case in ("head_on_sphere_sphere", "head_on_sphere_floor", "oblique_sphere_sphere"):
        worst = max(abs(collision_outcome(case, 25, s, phase=p, repeats=1)["energy"] - 1.0) for p in PHASES)
        assert worst < 2e-3                  # measured 1.4e-3 (floor), 6.9e-4 (sphere-sphere)
    # with friction an elastic normal law still never creates energy
    out = collision_outcome("oblique_sphere_floor", 25, CollisionSetup(restitution=1.0, friction=0.3), repeats=1)
    assert out["energy"] <= 1.0 + 1e-3


def test_frictionless_bed_taps_without_rotation_or_tangential_state():
    sim = crystal_bed(layers=2, mu=0.0, drive=Drive(frequency=7.5, amplitude=0.4413 * 0.02, relax_time=0.25))
    assert sim.omg is None and sim.th is None
    d = sim.tap(1)
    pos = sim.positions_in_d()
    assert np.isfinite(pos).all() and pos[:, 1].min() > 0.49
    assert math.isnan(d["dem_sliding_fraction"]) and d["dem_max_overlap"] < 0.02


def test_large_friction_mu_10_sticks_within_the_coulomb_limit_and_dissipates():
    s = small_sim([[2.0, 0.5 + 1e-4, 2.0]], mu=10.0, e=0.9, g=0.0)
    s.vel[0] = [1.0, -0.5, 0.0]
    ke0 = s.kinetic_energy()
    mat = s.material
    for step in range(400):
        s.advance(step, 1)
        alpha = 0.5 * mat.diameter - s.pos[0, 1]
        if alpha > 0:
            fn = max(0.0, min(mat.k1 * alpha, mat.k2 * alpha - (mat.k2 - mat.k1) * s.famax[0]))
            assert np.linalg.norm(s.fth[0, :3]) <= 10.0 * fn * (1 + 1e-9) + 1e-12
    assert s.pos[0, 1] > 0.5 * mat.diameter and s.vel[0, 1] > 0          # it bounced off
    assert s.kinetic_energy() < ke0 and np.isfinite(s.omg).all()
    # sticking: the contact point leaves with a slip speed far below the 1 m/s it came in with
    slip = s.vel[0, 0] + 0.5 * mat.diameter * s.omg[0, 2]
    assert abs(slip) < 0.5


# --- DEM: drives ---------------------------------------------------------------

def test_gamma_0_1_does_not_lift_the_bed_and_it_does_not_creep():
    a = Drive.amplitude_from_gamma(0.1, 7.5, 9.81)
    sim = crystal_bed(layers=3, drive=Drive(frequency=7.5, amplitude=a, relax_time=0.1))
    before = sim.positions_in_d()
    obs = ObservationParams(4.0, 4.0, margin=1.0)
    nu0 = observe(before, obs)["nu"]
    sim.tap(1)
    after = sim.positions_in_d()
    assert np.abs(after - before).max() < 1e-4          # in d
    assert abs(observe(after, obs)["nu"] - nu0) < 5e-5       # measured 1.6e-5


def test_gamma_20_throws_the_spheres_several_bed_heights_and_all_come_back():
    f = 15.0
    a = Drive.amplitude_from_gamma(20.0, f, 9.81)          # 1.1 d, floor speed 2.1 m/s
    sim = crystal_bed(layers=2, drive=Drive(frequency=f, amplitude=a))
    d = sim.material.diameter
    bed_top = sim.pos[:, 1].max() / d + 0.5
    omega = 2 * math.pi * f
    sim._set_drive(a, omega, 0.5 / f)                       # the tap's floor motion, observed as it goes
    step, top, low = 0, 0.0, np.inf
    total = int((0.5 / f + 3.0) / sim.dt)               # 3 s: the last spheres land after ~2.5 s
    while step < total:
        step += sim.advance(step, 500)
        lowest = sim.pos[:, 1].min() / d
        top, low = max(top, lowest), min(low, lowest)
    assert top > 10 * bed_top                 # the whole bed flew (lowest sphere ~27 d up; the highest 43 d)
    # when the last sphere lands depends on the (chaotic) flight: allow up to 3 s more to come to rest
    rest_by = total + int(3.0 / sim.dt)
    while step < rest_by and sim.kinetic_energy() / sim.n >= 1e-8:
        step += sim.advance(step, 500)
        low = min(low, sim.pos[:, 1].min() / d)
    pos = sim.positions_in_d()
    assert pos.shape == (32, 3) and np.isfinite(pos).all()
    assert low > 0.45 and pos[:, 1].min() > 0.49             # none below the floor, none tunnelled
    assert pos[:, 1].max() < 2.5 and sim.kinetic_energy() / sim.n < 1e-8   # all back and at rest
    assert sim.D[K.D_MAX_ALPHA] / sim.material.diameter < 0.05


def test_f_200_hz_tap_is_resolved_and_barely_moves_the_bed():
    f = 200.0
    a = Drive.amplitude_from_gamma(2.0, f, 9.81)
    sim = crystal_bed(layers=2, drive=Drive(frequency=f, amplitude=a, relax_time=0.05))
    assert 0.5 / f / sim.dt > 100                            # the half-sine gets > 100 steps
    before = sim.positions_in_d()
    d = sim.tap(1)
    assert np.isfinite(sim.positions_in_d()).all()
    assert np.abs(sim.positions_in_d() - before).max() < 0.01
    assert d["dem_max_overlap"] < 0.01


# --- small beds ---------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2])
def test_mc_one_and_two_spheres_run_and_report_the_global_solids_fraction(tmp_path, n):
    # observe.margin = 0: the bulk region is the monolayer [0, 1 d] (with a margin none is left)
    rc, out = run_cli(tmp_path, MC_TINY, f"n_particles={n}", "observe.margin=0")
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert ds.attrs["status"] == "complete" and (ds["mc_budget_hit"].values == 0).all()
        y = ds["position"].values[:, 1]
        assert y.min() >= 0.5 and y.max() < 0.5 + 1e-3          # on the floor (after a settle)
        assert np.isfinite(ds["nu_global"]).all() and np.isfinite(ds["nu"]).all()


@pytest.mark.parametrize("n", [1, 2])
def test_mc_one_and_two_spheres_with_a_margin_are_refused_for_want_of_a_bulk_region(tmp_path, n):
    rc, out = run_cli(tmp_path, MC_TINY, f"n_particles={n}")
    assert rc == 2 and not out.exists()


@pytest.mark.parametrize("n", [1, 2])
def test_dem_one_and_two_spheres_pour_and_tap_onto_the_floor(tmp_path, n):
    rc, out = run_cli(tmp_path, DEM_SMALL, f"n_particles={n}", "box={lx: 4.0, lz: 4.0}", "observe.margin=0",
                      "drive.relax_time=2.0", "drive.relax_max=2.0")   # a lone sphere bounces ~1 s
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert ds.attrs["status"] == "complete"
        y = ds["position"].values[:, 1]
        # resting on the floor; the overlap keeps the Walton-Braun set alpha0 = alpha_max (1 - e^2) of
        # the last landing: measured 0.5 - y = 1.5e-4 d (N = 2), about 6 mg/K1
        assert np.all((0.5 - y > 0) & (0.5 - y < 1e-3))
        assert ds["dem_kinetic_energy"].values[-1] < 1e-8


def test_a_poured_bed_of_24_spheres_on_a_4x4_floor():
    pos = random_placement(24, 4.0, 4.0, stage_rng(0, 0), 0.3)
    assert pos.shape == (24, 3)


# --- beds touching the floor, overlaps ------------------------------------------

def test_mc_crystal_exactly_on_the_floor_taps(tmp_path):
    rc, out = run_cli(tmp_path, MC_TINY, "n_particles=32", "initial.state=crystal", "observe.margin=0")
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert ds["nu_global"].values[0] == pytest.approx(32 * math.pi / 6 / (16 * (0.5 + 1 / math.sqrt(2) + 0.5)))
        assert ds["position"].values[:, 1].min() >= 0.5 and ds["mc_budget_hit"].values[1] == 0


def test_dem_spheres_exactly_touching_the_floor_sink_to_the_static_overlap():
    pos = np.array([[x + 0.5, 0.5, z + 0.5] for x in range(4) for z in range(4)], float)
    s = small_sim(pos, mu=0.1, e=0.9)
    s.settle("touching bed")
    sag = s.mass * 9.81 / s.material.k1 / s.material.diameter
    y = s.positions_in_d()[:, 1]
    # dropped from zero overlap the spheres load to alpha_max = 2 sag and then ring without loss on
    # the K2 line, between alpha0 = 2 sag (1 - e^2) and 2 sag: 0.38 sag <= 0.5 - y <= 2 sag
    assert np.all((0.5 - y >= 0.38 * sag * (1 - 1e-3)) & (0.5 - y <= 2.0 * sag * (1 + 1e-3)))
    assert np.allclose(y, y[0], rtol=0, atol=1e-9)            # all alike: no sphere-sphere force appeared


def _mc_file_with_positions(tmp_path, pos):
    rc, base = run_cli(tmp_path, MC_TINY, f"n_particles={len(pos)}", "initial.state=crystal", "observe.margin=0",
                       taps=0, name="base.nc")
    assert rc == 0
    with xr.open_dataset(base) as ds:
        ds = ds.load()
    ds["position"].values[:] = pos
    path = tmp_path / "overlapping.nc"
    ds.attrs.pop("data_sha256", None)              # a bed written by another tool: no checksum
    ds.to_netcdf(path)
    return path


def test_mc_overlapping_start_is_refused_and_nothing_is_written(tmp_path, capsys):
    pos = fcc_crystal(4, 4, 2)
    pos[1, 0] = pos[0, 0] + 0.5                     # two centres 0.5 d apart
    path = _mc_file_with_positions(tmp_path, pos)
    rc, out = run_cli(tmp_path, MC_TINY, "n_particles=32", "observe.margin=0", "initial.state=file",
                    f"initial.path={path}")
    err = capsys.readouterr().err
    assert rc != 0 and "overlapping spheres" in err and ">= 1" in err
    assert not out.exists() and not Path(str(out) + ".partial.nc").exists()


def test_mc_overlapping_start_is_a_scene_error_naming_initial_path(tmp_path, capsys):
    pos = fcc_crystal(4, 4, 2)
    pos[1, 0] = pos[0, 0] + 0.5
    path = _mc_file_with_positions(tmp_path, pos)
    rc, _ = run_cli(tmp_path, MC_TINY, "n_particles=32", "observe.margin=0", "initial.state=file",
                    f"initial.path={path}")
    assert rc == 2 and "initial.path" in capsys.readouterr().err


def test_dem_slight_overlaps_are_resolved_by_the_springs():
    pos = fcc_crystal(4, 4, 2)
    pos[:, 1] -= 0.005                               # every floor and sphere contact 0.5 % d too close
    s = small_sim(pos, mu=0.1)
    s.settle("overlapping start")
    assert np.isfinite(s.pos).all() and s.positions_in_d()[:, 1].min() > 0.499
    assert s.kinetic_energy() / s.n < 1e-8


def test_dem_deep_overlaps_are_refused_at_the_first_step_naming_the_limit():
    s = small_sim([[2.0, 2.0, 2.0], [2.7, 2.0, 2.0]], mu=0.1, g=0.0)      # 30 % d overlap
    with pytest.raises(DEMInstability, match=r"overlap 0\.29\d* d .* exceeds the limit 0\.05 d"):
        s.settle("deep overlap")


def test_dem_user_dt_above_the_stable_bound_is_refused_naming_both(tmp_path, capsys):
    rc, out = run_cli(tmp_path, DEM_SMALL, "n_particles=48", "box={lx: 4.0, lz: 4.0}", "integrator.dt=1e-3")
    err = capsys.readouterr().err
    assert rc != 0 and "integrator.dt = 0.001" in err and "stable bound" in err and "force_dt" in err
    assert not out.exists()


# --- MC: intensities and the settle -------------------------------------------

@pytest.mark.parametrize("gamma", [0.0, 1e-6])
def test_mc_zero_and_tiny_lift_leave_a_settled_bed_almost_unchanged(tmp_path, gamma):
    rc, out = run_cli(tmp_path, MC_TINY, f"tap.gamma={gamma}", taps=2)
    assert rc == 0
    with xr.open_dataset(out) as ds:
        # a tap with no lift is one more settle of the poured bed from delta0: it goes on compacting
        # what the pour's criterion left (measured +0.0132 for both, seed 0), never loosens it
        dnu = float(ds["nu"][2] - ds["nu"][0])
        assert -1e-3 < dnu < 0.03
        assert (ds["mc_budget_hit"].values == 0).all()


def test_mc_lift_of_five_diameters_settles_back(tmp_path):
    rc, out = run_cli(tmp_path, MC_TINY, "tap.gamma=5", taps=2)
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert (ds["mc_budget_hit"].values == 0).all() and np.isfinite(ds["nu"]).all()
        assert ds["height"].values[2] < ds["height"].values[0] + 0.5


def test_mc_step_size_larger_than_the_box_is_refused(tmp_path, capsys):
    rc, out = run_cli(tmp_path, MC_TINY, "settle.delta0=3.0")
    err = capsys.readouterr().err
    assert rc == 2 and "settle.delta0 = 3.0 exceeds half the box width (2.0 d)" in err
    assert not out.exists()


def test_mc_step_size_collapses_to_delta_min_and_the_settle_still_ends(tmp_path):
    rc, out = run_cli(tmp_path, MC_TINY, "settle.adapt_interval=100", "settle.adapt_factor=0.5")
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert ds["mc_delta"].values[1] == pytest.approx(1e-3) and ds["mc_budget_hit"].values[1] == 0


def test_mc_settle_that_never_converges_stops_at_its_budget_flagged(tmp_path):
    rc, out = run_cli(tmp_path, MC_TINY, "settle.tolerance=1e-12", "settle.consecutive=5",
                      "settle.max_steps_per_particle=600", taps=2)
    assert rc == 0
    with xr.open_dataset(out) as ds:
        assert (ds["mc_budget_hit"].values[1:] == 1).all()
        assert (ds["mc_steps"].values[1:] == 600 * 72).all()
