"""Microstructure: ensemble profiles average and integrate correctly, the <N_c>(nu) regression
recovers a known line within its errors, contact-number distributions are normalised."""
import numpy as np
import pytest
import xarray as xr

from analysis.stats.microstructure import (contact_distribution, coordination_against_nu, ensemble_profiles,
                                     integrate_profile, linear_fit, profile_map)
from simcore.observables import MAX_CONTACTS, ObservationParams, observe
from simcore.packings import fcc_crystal


def cube_from(per_seed, dims, coords):
    return xr.Dataset({k: (dims[k], v) for k, v in per_seed.items()}, coords=coords)


def test_profiles_of_a_synthetic_cube_average_to_the_known_mean_with_the_right_error():
    """Seeds come in pairs f + e and f - e: the ensemble mean is f exactly, sigma = e."""
    gammas, taps, y = np.array([0.1, 0.3]), np.arange(4), np.linspace(0.025, 9.975, 200)
    f = (0.6 + 0.01 * gammas[:, None, None] * taps[None, :, None]) * np.exp(-((y - 5) / 3) ** 2)[None, None, :]
    e = 0.002 + 0.001 * np.sin(y)[None, None, :] * np.ones_like(f)
    m = 6
    per_seed = np.stack([f + e if k % 2 == 0 else f - e for k in range(m)], axis=1)
    cube = cube_from({"nu_profile": per_seed, "n_bar": per_seed / 100},
                     {"nu_profile": ("gamma", "seed", "tap", "y"), "n_bar": ("gamma", "seed", "tap", "y")},
                     {"gamma": gammas, "seed": np.arange(m), "tap": taps, "y": y})
    prof = ensemble_profiles(cube, taps=[0, 3])
    assert prof["nu_profile_mean"].dims == ("gamma", "tap", "y")
    assert list(prof["tap"].values) == [0, 3]
    assert np.allclose(prof["nu_profile_mean"], f[:, [0, 3]])
    assert np.allclose(prof["nu_profile_sigma"], np.abs(e[:, [0, 3]]))
    assert np.allclose(prof["nu_profile_stderr"], np.abs(e[:, [0, 3]]) / np.sqrt(m - 1))
    assert np.allclose(prof["n_bar_mean"], f[:, [0, 3]] / 100)
    for v in prof.variables.values():
        assert "units" in v.attrs and "long_name" in v.attrs
    full = profile_map(cube, "nu_profile", y_max=5.0)
    assert full["nu_profile_mean"].sizes["tap"] == taps.size and float(full["y"].max()) <= 5.0


def test_ensemble_profiles_of_real_beds_integrate_to_the_solid_volume_and_all_centres():
    """nu(y) from exact slab volumes integrates to N (pi/6) / (Lx Lz); n_bar sums to 1."""
    p = ObservationParams(lx=6.0, lz=6.0, profile_top=12.0)
    rng = np.random.default_rng(0)
    base = fcc_crystal(6, 6, 10)
    seeds = []
    for _ in range(3):
        pos = base + rng.uniform(-0.05, 0.05, base.shape) * np.array([1.0, 0.0, 1.0])  # lateral jiggle only
        obs = observe(pos, p)
        seeds.append([obs["nu_profile"], obs["n_bar"]])
    seeds = np.array(seeds)[:, :, None, :]   # seed, var, tap, y
    dims = ("seed", "tap", "y")
    cube = cube_from({"nu_profile": seeds[:, 0], "n_bar": seeds[:, 1]}, {"nu_profile": dims, "n_bar": dims},
                     {"seed": np.arange(3), "tap": [0], "y": p.bin_centres})
    prof = ensemble_profiles(cube, taps=0)
    assert integrate_profile(prof["nu_profile_mean"]).item() == pytest.approx(base.shape[0] * np.pi / 6 / 36.0, rel=1e-9)
    assert prof["n_bar_mean"].sum("y").item() == pytest.approx(1.0)
    # deep in the crystal the layer-averaged solids fraction is close packing
    inner = prof["nu_profile_mean"].sel(y=slice(2.0, 2.0 + 2 / np.sqrt(2)))
    assert float(inner.mean()) == pytest.approx(np.pi / (3 * np.sqrt(2)), rel=0.02)


def test_weighted_linear_fit_recovers_a_known_line_with_calibrated_errors():
    rng = np.random.default_rng(5)
    x = np.linspace(0.56, 0.64, 25)
    err = np.linspace(0.02, 0.06, x.size)
    pulls, r2 = [], []
    for _ in range(400):
        fit = linear_fit(x, -20.0 + 45.0 * x + rng.normal(size=x.size) * err, y_err=err)
        pulls.append([(fit.slope - 45.0) / fit.slope_err, (fit.intercept + 20.0) / fit.intercept_err])
        r2.append(fit.r_squared)
    pulls = np.array(pulls)
    assert np.all(np.abs(pulls.mean(0)) < 4 / np.sqrt(400)) and np.all(np.abs(pulls.std(0) - 1) < 4 / np.sqrt(800))
    assert np.mean(r2) > 0.9
    exact = linear_fit(x, 1.0 + 2.0 * x)
    assert exact.slope == pytest.approx(2.0) and exact.intercept == pytest.approx(1.0) and exact.r_squared == pytest.approx(1.0)
    flat = linear_fit(x, rng.normal(size=x.size), y_err=np.ones(x.size))
    assert flat.r_squared < 0.5 and abs(flat.slope) < 4 * flat.slope_err


def test_errors_in_nu_are_accounted_for():
    """Errors in x as large as those in y: with them the slope pulls are calibrated (the plain
    weighted fit would be biased towards a flatter line and too confident)."""
    rng = np.random.default_rng(6)
    x0 = np.linspace(0.0, 1.0, 30)
    xe, ye = np.full(x0.size, 0.03), np.full(x0.size, 0.03)
    pulls = []
    for _ in range(400):
        fit = linear_fit(x0 + rng.normal(size=x0.size) * xe, 2.0 * x0 + rng.normal(size=x0.size) * ye, ye, xe)
        pulls.append((fit.slope - 2.0) / fit.slope_err)
    pulls = np.array(pulls)
    assert abs(pulls.mean()) < 4 / np.sqrt(400) and abs(pulls.std() - 1) < 4 / np.sqrt(800)


def test_coordination_against_nu_of_a_synthetic_cube_recovers_the_line():
    rng = np.random.default_rng(7)
    gammas, taps, m = np.array([0.1, 0.25, 0.5]), np.arange(30), 8
    nu_true = 0.58 + 0.04 * (1 - np.exp(-taps / (10 * (1 + gammas[:, None]))))
    nu = nu_true[:, None, :] + rng.normal(size=(3, m, taps.size)) * 1e-3
    zc = 6.0 * nu + rng.normal(size=nu.shape) * 0.05
    cube = xr.Dataset({"nu": (("gamma", "seed", "tap"), nu), "coordination": (("gamma", "seed", "tap"), zc)},
                      coords={"gamma": ("gamma", gammas, {"units": "d"}), "seed": np.arange(m), "tap": taps})
    points, fit = coordination_against_nu(cube)
    assert points.sizes["point"] == 3 * taps.size
    assert abs(fit.slope - 6.0) < 4 * fit.slope_err and abs(fit.intercept) < 4 * fit.intercept_err
    assert 0.0 < fit.r_squared <= 1.0 and points.attrs["fit_slope"] == fit.slope
    assert points["point_gamma"].attrs["units"] == "d"
    assert np.allclose(points["coordination_line"], fit.predict(points["nu_line"]))


def test_contact_distribution_is_normalised_and_gives_the_mean_contact_number():
    rng = np.random.default_rng(8)
    m, taps, k = 5, np.arange(3), np.arange(MAX_CONTACTS)
    p_true = np.exp(-0.5 * ((k - 6.0) / 1.2) ** 2)
    p_true /= p_true.sum()
    counts = rng.multinomial(500, p_true, size=(m, taps.size))
    dist = counts / 500.0
    dist[0, 2] = 0.0   # a seed without bulk spheres at tap 2: left out, not averaged in as zeros
    cube = xr.Dataset({"coordination_distribution": (("seed", "tap", "n_contacts"), dist)},
                      coords={"seed": np.arange(m), "tap": taps, "n_contacts": k})
    ds = contact_distribution(cube, taps=[0, 2])
    assert np.allclose(ds["normalisation"], 1.0)
    assert np.allclose(ds["mean_contacts"], 6.0, atol=4 * 1.2 / np.sqrt(500 * (m - 1)))
    assert np.allclose(ds["coordination_distribution_mean"].sel(tap=2), dist[1:, 2].mean(0))
    assert ds["coordination_distribution_stderr"].dims == ("tap", "n_contacts")
