"""Microstructure of the ensembles: profiles, the (tap x y) map, <N_c> against nu, N_c distributions.

Inputs are ensemble cubes (`analysis.stats.ensemble.cube`) holding the per-seed variables, e.g.
nu_profile(gamma, seed, tap, y), n_bar(..., seed, tap, y), nu(..., seed, tap),
coordination(..., seed, tap), coordination_distribution(..., seed, tap, n_contacts)
(pass them in `variables=` when building the cube).  Ensemble statistics over `seed`
follow analysis.stats.ensemble: the mean, the population sigma (ddof = 0) and the standard
error sigma / sqrt(M - 1), M the number of seeds with a finite value.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr
from scipy.optimize import minimize_scalar

from analysis.stats.ensemble import seed_statistics
from analysis.store.cf import units_attrs, units_of

PROFILE_ATTRS = {
    "nu_profile": ("1", "solids fraction in the bin"),
    "n_bar": ("1", "fraction of all sphere centres in the bin"),
}


def tap_dim(da):
    """The tap dimension of a variable: `profile_tap` for the profiles and distributions
    of realization files (kept on a schedule), `tap` for per-tap variables."""
    return "profile_tap" if "profile_tap" in da.dims else "tap"


def _stats_dataset(cube, variables, attrs_table, taps=None):
    dim = tap_dim(cube[variables[0]]) if variables else "tap"
    sel = cube if taps is None else cube.sel({dim: list(np.atleast_1d(taps))})
    out = xr.Dataset()
    for v in variables:
        units, long_name = attrs_table.get(v, (units_of(cube[v].attrs), cube[v].attrs.get("long_name", v)))
        units = units_attrs(units) if isinstance(units, str) else units
        mean, sigma, se = seed_statistics(sel[v])
        m = int(sel.sizes["seed"])
        out[f"{v}_mean"] = mean.assign_attrs(**units, long_name=f"ensemble mean over {m} seeds of: {long_name}")
        out[f"{v}_sigma"] = sigma.assign_attrs(**units, long_name=f"population standard deviation over seeds of {v}")
        out[f"{v}_stderr"] = se.assign_attrs(**units, long_name=f"standard error of the ensemble mean of {v}")
    out.attrs["n_seeds"] = int(sel.sizes["seed"])
    return _with_coord_attrs(out)


def _with_coord_attrs(ds):
    defaults = {"tap": ("1", "tap number (0 = initial state)"),
                "y": ("d", "height of the bin centre above the floor"),
                "n_contacts": ("1", "contacts per sphere (last bin: or more)")}
    for c, (units, long_name) in defaults.items():
        if c in ds.coords:
            if "units" not in ds[c].attrs:
                ds[c].attrs.update(units_attrs(units))
            ds[c].attrs.setdefault("long_name", long_name)
    for c in ds.coords:
        ds[c].attrs.setdefault("units", "1")
        ds[c].attrs.setdefault("long_name", str(c))
    return ds


def ensemble_profiles(cube: xr.Dataset, taps, variables=("nu_profile", "n_bar")):
    """Ensemble-averaged profiles nu(y) and n_bar(y) at the requested taps, with their
    standard errors over seeds: {v}_mean, {v}_sigma, {v}_stderr over (..., tap, y)."""
    return _stats_dataset(cube, [v for v in variables if v in cube], PROFILE_ATTRS, taps=taps)


def profile_map(cube: xr.Dataset, variable="n_bar", taps=None, y_max=None):
    """The (tap x y) evolution map of an ensemble-averaged profile (all taps by default),
    optionally cut at y <= y_max, with the standard error alongside."""
    ds = _stats_dataset(cube, [variable], PROFILE_ATTRS, taps=taps)
    if y_max is not None:
        ds = ds.sel(y=ds["y"] <= y_max)
    ds.attrs["map"] = f"{variable}(tap, y)"
    return ds


def integrate_profile(profile: xr.DataArray, dim="y"):
    """Integral over `dim` of a binned profile: sum(value * bin width) with the width from the
    spacing of the (uniform) bin centres.  For nu_profile this is the solid height
    N (pi/6) / (Lx Lz) in d; for n_bar use .sum('y') (a fraction per bin)."""
    y = profile[dim].values
    width = float(np.mean(np.diff(y))) if y.size > 1 else 1.0
    return (profile * width).sum(dim)


@dataclass(frozen=True, eq=False)
class LinearFit:
    """y = intercept + slope x, with standard errors and their covariance."""
    slope: float
    slope_err: float
    intercept: float
    intercept_err: float
    covariance: np.ndarray   # of (intercept, slope)
    r_squared: float         # weighted 1 - SS_res / SS_tot
    chi2_reduced: float      # NaN for an unweighted fit
    dof: int
    n_points: int
    weighted: bool

    def predict(self, x):
        return self.intercept + self.slope * np.asarray(x)

    def as_dict(self):
        return {k: v for k, v in self.__dict__.items() if k != "covariance"}


def linear_fit(x, y, y_err=None, x_err=None):
    """Straight-line fit with parameter errors and R^2.

    With y_err: weighted least squares, weights 1/s^2 with absolute errors.  With x_err as
    well: the errors-in-both-variables (York / Deming) fit, minimising
    S(a, b) = sum (y - a - b x)^2 / (y_err^2 + b^2 x_err^2) over both a and b (the slope in
    the denominator too: fixing the weights at a previous slope, the plain effective-variance
    iteration, leaves the attenuation bias in); the covariance is 2 H^-1, H the Hessian of S.
    Without errors: ordinary least squares with errors from the residual scatter.
    R^2 = 1 - sum w (y - fit)^2 / sum w (y - <y>_w)^2 with the same weights."""
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    weighted = y_err is not None
    ye = np.ones_like(y) if y_err is None else np.asarray(y_err, dtype=float).ravel()
    xe = np.zeros_like(x) if x_err is None else np.asarray(x_err, dtype=float).ravel()
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(ye) & np.isfinite(xe) & (ye > 0)
    x, y, ye, xe = x[ok], y[ok], ye[ok], xe[ok]
    n = x.size
    if n < 3:
        raise ValueError(f"need at least 3 finite points, got {n}")
    A = np.column_stack([np.ones(n), x])

    def wls(w):
        cov = np.linalg.inv(A.T @ (A * w[:, None]))
        return cov @ (A.T @ (w * y)), cov

    coef, cov = wls(1.0 / ye ** 2)
    w = 1.0 / ye ** 2
    if x_err is not None and np.any(xe > 0):
        def s_of_b(b):  # S minimised over a at fixed b
            wb = 1.0 / (ye ** 2 + b * b * xe ** 2)
            a = np.sum(wb * (y - b * x)) / np.sum(wb)
            return float(np.sum(wb * (y - a - b * x) ** 2))

        b0 = coef[1]
        step = 10.0 * np.sqrt(cov[1, 1]) + 1e-12 * max(abs(b0), 1.0)
        res = minimize_scalar(s_of_b, bracket=(b0 - step, b0 + step), method="brent",
                              options={"xtol": 1e-12})
        b = float(res.x)
        w = 1.0 / (ye ** 2 + b * b * xe ** 2)
        a = float(np.sum(w * (y - b * x)) / np.sum(w))
        coef = np.array([a, b])

        def s_full(q):
            wq = 1.0 / (ye ** 2 + q[1] ** 2 * xe ** 2)
            return np.sum(wq * (y - q[0] - q[1] * x) ** 2)

        h = np.array([1e-4 * max(np.sqrt(cov[0, 0]), 1e-12), 1e-4 * max(np.sqrt(cov[1, 1]), 1e-12)])
        H = np.empty((2, 2))
        for i in range(2):
            for j in range(2):
                ei, ej = np.eye(2)[i] * h[i], np.eye(2)[j] * h[j]
                H[i, j] = (s_full(coef + ei + ej) - s_full(coef + ei - ej) - s_full(coef - ei + ej)
                           + s_full(coef - ei - ej)) / (4 * h[i] * h[j])
        cov = 2.0 * np.linalg.inv(H)
    resid = y - A @ coef
    dof = n - 2
    chi2 = float(np.sum(w * resid ** 2))
    if not weighted:
        cov = cov * chi2 / dof   # residual variance
    ybar = np.sum(w * y) / np.sum(w)
    ss_tot = float(np.sum(w * (y - ybar) ** 2))
    r2 = 1.0 - chi2 / ss_tot if ss_tot > 0 else np.nan
    return LinearFit(float(coef[1]), float(np.sqrt(cov[1, 1])), float(coef[0]), float(np.sqrt(cov[0, 0])), cov,
                     float(r2), chi2 / dof if weighted else np.nan, dof, n, weighted)


def coordination_against_nu(cube: xr.Dataset, taps=None, use_x_errors=True):
    """<N_c> against nu: one point per (swept parameters, tap) from the ensemble means over
    seeds, with their standard errors, and the weighted straight line through them.

    Returns (Dataset over `point` with nu, nu_err, coordination, coordination_err, the
    originating coordinates as variables, and the fitted line on a nu grid `nu_line`;
    LinearFit).  The fit weights by the <N_c> errors and, with use_x_errors, also by the
    nu errors (errors in both variables, see `linear_fit`)."""
    sel = cube if taps is None else cube.sel(tap=list(np.atleast_1d(taps)))
    nu_m, _, nu_se = seed_statistics(sel["nu"])
    zc_m, _, zc_se = seed_statistics(sel["coordination"])
    dims = [d for d in nu_m.dims]
    stacked = xr.Dataset({"nu": nu_m, "nu_err": nu_se, "coordination": zc_m, "coordination_err": zc_se})
    stacked = stacked.stack(point=dims).reset_index("point")
    keep = np.isfinite(stacked["nu"].values) & np.isfinite(stacked["coordination"].values)
    stacked = stacked.isel(point=np.flatnonzero(keep))
    stacked = stacked.drop_vars([c for c in stacked.coords]).assign(
        **{f"point_{d}": ("point", stacked[d].values) for d in dims})
    single_seed = not np.all(np.isfinite(stacked["coordination_err"].values))
    fit = linear_fit(stacked["nu"].values, stacked["coordination"].values,
                     None if single_seed else stacked["coordination_err"].values,
                     stacked["nu_err"].values if (use_x_errors and not single_seed) else None)
    ds = stacked
    ds["nu"].attrs.update(units="1", long_name="ensemble mean bulk solids fraction nu")
    ds["nu_err"].attrs.update(units="1", long_name="standard error of nu")
    ds["coordination"].attrs.update(units="1", long_name="ensemble mean coordination number <N_c>")
    ds["coordination_err"].attrs.update(units="1", long_name="standard error of <N_c>")
    for d in dims:
        src = cube[d].attrs if d in cube.coords else {}
        ds[f"point_{d}"].attrs.update(units=src.get("units", "1"), long_name=f"{d} of the point")
    grid = np.linspace(float(ds["nu"].min()), float(ds["nu"].max()), 50)
    ds = ds.assign_coords(nu_line=("nu_line", grid, {"units": "1", "long_name": "nu on the fitted line"}))
    ds["coordination_line"] = ("nu_line", fit.predict(grid),
                               {"units": "1", "long_name": "fitted <N_c> = intercept + slope nu"})
    ds.attrs.update({f"fit_{k}": (int(v) if isinstance(v, (bool, np.bool_)) else v)
                     for k, v in fit.as_dict().items()})
    ds.attrs["fit"] = "weighted least squares" + (", errors in both variables (York)" if use_x_errors else "")
    return ds, fit


def contact_distribution(cube: xr.Dataset, taps=None):
    """Ensemble contact-number distribution P(N_c) (over bulk spheres) at the requested taps:
    mean over seeds with its standard error, its normalisation (sum over n_contacts, 1 when
    every seed had bulk spheres) and the mean N_c it implies (the last bin holds 'or more',
    so this is a lower bound when it is occupied).  Seeds with an empty distribution (no
    bulk spheres) are left out."""
    dist = cube["coordination_distribution"]
    dist = dist if taps is None else dist.sel({tap_dim(dist): list(np.atleast_1d(taps))})
    dist = dist.where(dist.sum("n_contacts") > 0)
    ds = _stats_dataset(xr.Dataset({"coordination_distribution": dist}), ["coordination_distribution"],
                        {"coordination_distribution": ("1", "fraction of bulk spheres with N_c contacts")})
    mean = ds["coordination_distribution_mean"]
    ds["normalisation"] = mean.sum("n_contacts").assign_attrs(units="1", long_name="sum of P(N_c) over N_c")
    ds["mean_contacts"] = (mean * mean["n_contacts"]).sum("n_contacts").assign_attrs(
        units="1", long_name="mean N_c of the distribution (last bin counted at its value)")
    return _with_coord_attrs(ds)
