"""Portraits: a synthetic cube with a known improvement field gives that field, with honest errors."""
import numpy as np
import pytest
import xarray as xr

from analysis.stats.ensemble import summarize
from analysis.stats.fits import fit_dataset, kww
from analysis.stats.portrait import add_gamma_coordinate, improvement, improvement_portrait

A = np.array([0.05, 0.1, 0.2, 0.4])     # a/d
F = np.array([10.0, 30.0, 60.0])         # Hz
TAPS = np.arange(0, 121, dtype=float)


def known_field():
    """nu_0 and nu_inf over (a/d, f): the improvement peaks at intermediate amplitude."""
    a, f = np.meshgrid(A, F, indexing="ij")
    nu0 = 0.58 + 0.002 * np.log(f / 10)
    nu_inf = 0.60 + 0.03 * np.exp(-((np.log(a / 0.15)) ** 2)) * (1 + f / 200)
    return nu0, nu_inf


def synthetic_cube(seed_sigma, tau, m=10, rng=None):
    rng = np.random.default_rng(1) if rng is None else rng
    nu0, nu_inf = known_field()
    truth = kww(TAPS[None, None, :], nu_inf[..., None], tau, 0.7, nu0[..., None])
    nu = truth[:, :, None, :] + rng.normal(size=(A.size, F.size, m, TAPS.size)) * seed_sigma
    cube = xr.Dataset({"nu": (("amplitude_over_d", "frequency", "seed", "tap"), nu, {"units": "1"})},
                      coords={"amplitude_over_d": ("amplitude_over_d", A, {"units": "1", "long_name": "a/d"}),
                              "frequency": ("frequency", F, {"units": "Hz", "long_name": "f"}),
                              "seed": np.arange(m), "tap": TAPS})
    return cube, (nu_inf - nu0) / nu0


def test_steady_cube_gives_the_known_improvement_field():
    cube, truth = synthetic_cube(seed_sigma=4e-4, tau=5.0)   # sigma < 0.001, relaxed well before the end
    summary = summarize(cube)
    for c in (None, cube):
        por = improvement_portrait(summary, ("amplitude_over_d", "frequency"), n_final=30, cube=c)
        assert por["improvement"].dims == ("amplitude_over_d", "frequency")
        assert bool(por["reliable"].all())
        pull = (por["improvement"].values - truth) / por["improvement_err"].values
        assert np.all(np.abs(pull) < 4), pull
    assert por["improvement"].attrs["units"] == "1" and por["frequency"].attrs["units"] == "Hz"
    assert np.array_equal(por["amplitude_over_d"], A)


def test_portrait_from_fits_recovers_the_field_where_the_runs_are_still_relaxing():
    cube, truth = synthetic_cube(seed_sigma=3e-3, tau=15.0)   # sigma > 0.001: never steady
    summary = summarize(cube)
    fits = fit_dataset(summary, "amplitude_over_d")
    por = improvement_portrait(summary, ("amplitude_over_d", "frequency"), fits=fits, n_final=10)
    assert np.all(por["source"].values == "fit") and bool(por["reliable"].all())
    pull = (por["improvement"].values - truth) / por["improvement_err"].values
    assert np.all(np.abs(pull) < 4), pull
    for v in por.data_vars.values():
        assert "units" in v.attrs and "long_name" in v.attrs


def test_the_propagated_improvement_error_matches_a_gaussian_sample():
    """Monte Carlo of correlated (nu_inf, nu_0): the sample spread of I equals the propagated error."""
    rng = np.random.default_rng(3)
    mean = np.array([0.63, 0.58])
    for rho in (0.0, 0.6):
        s = np.array([2e-3, 1e-3])
        cov = np.array([[s[0] ** 2, rho * s[0] * s[1]], [rho * s[0] * s[1], s[1] ** 2]])
        draws = rng.multivariate_normal(mean, cov, size=40000)
        sample = (draws[:, 0] - draws[:, 1]) / draws[:, 1]
        I, err = improvement(mean[0], s[0], mean[1], s[1], cov[0, 1])
        assert I == pytest.approx((0.63 - 0.58) / 0.58)
        assert err == pytest.approx(sample.std(), rel=0.03)


def test_gamma_coordinate_of_a_vibration_portrait():
    cube, _ = synthetic_cube(seed_sigma=4e-4, tau=5.0, m=3)
    por = add_gamma_coordinate(improvement_portrait(summarize(cube), ("amplitude_over_d", "frequency")),
                               "amplitude_over_d", "frequency", d=0.02)
    # SPEC reference tap: f = 7.5 Hz, a/d = 0.4413 gives Gamma = 2 (that a/d is for g = 9.8;
    # with g = 9.81 it gives 1.998)
    ref = add_gamma_coordinate(xr.Dataset(coords={"a": [0.4413], "f": [7.5]}), "a", "f", d=0.02)
    assert float(ref["Gamma"].squeeze()) == pytest.approx(2.0, rel=2e-3)
    a, f = 0.1, 30.0
    expected = a * 0.02 * (2 * np.pi * f) ** 2 / 9.81
    assert float(por["Gamma"].sel(amplitude_over_d=a, frequency=f)) == pytest.approx(expected)
    assert por["Gamma"].dims == ("amplitude_over_d", "frequency") and por["Gamma"].attrs["units"] == "1"
