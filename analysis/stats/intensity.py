"""nu_inf against intensity and the critical intensity (SPEC "Fits and derived results").

`nu_infinity_against_intensity` takes nu_inf per intensity from a steady state where
the ensemble reached one and from the fits (analysis.stats.fits) elsewhere;
`critical_intensity` locates the maximum of nu_inf against intensity with its error;
`abscissa` gives the intensity of each swept point in any convention (the swept value,
or one recorded per tap: Gamma, epsilon, the lift energy, ...).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

from analysis.stats.ensemble import initial_state, standard_error
from analysis.store.realization import INTENSITY_VARIABLES

# swept dimensions that set the bed's size (finite-size sweeps), not the intensity of its taps
BED_SIZE = ("n_particles", "lx", "lz")


def abscissa(ens: xr.Dataset, name, dims):
    """The intensity `name` of every swept point, as a DataArray over the swept `dims`.

    `name` is a swept dimension (its coordinate, as given), a per-tap variable of the
    realizations (e.g. drive_epsilon, mc_lift_energy) or a short name of
    INTENSITY_VARIABLES (Gamma, amplitude_over_d, amplitude, omega, frequency, duration,
    height_before, epsilon, lift_energy).  A recorded one is averaged over the seeds and
    over taps 1..n (tap 0 has none): for a drive that is the same at every tap (A, Gamma,
    omega, ...) this is its value; epsilon and the lift energy change as the bed compacts,
    and the average is the intensity the bed received.  The spread (population sigma over
    seeds and taps) is in attrs["sigma_max"]."""
    if name in ens.dims:
        return ens[name]
    candidates = INTENSITY_VARIABLES.get(name, ()) + (name,)
    var = next((v for v in candidates if v in ens.data_vars and "tap" in ens[v].dims), None)
    if var is None:
        known = sorted(set(INTENSITY_VARIABLES) | set(dims))
        raise ValueError(f"abscissa {name!r}: neither a swept parameter nor an intensity recorded per tap "
                         f"(known: {', '.join(known)})")
    values = ens[var].where(ens["tap"] >= 1)
    over = [d for d in ("seed", "tap") if d in values.dims]
    mean = values.mean(over).compute()
    extra = [d for d in mean.dims if d not in dims]
    if extra:
        raise ValueError(f"abscissa {name!r}: {var} also varies along {extra}")
    spread = float(values.std(over).max()) if values.count() else float("nan")
    return mean.assign_attrs(units=ens[var].attrs.get("units", "1"),
                             long_name=f"{ens[var].attrs.get('long_name', var)} (mean over seeds and taps 1..n)",
                             variable=var, sigma_max=spread)


def _final_window(summary, n_final, variable="nu"):
    ntap = summary.sizes["tap"]
    n_final = int(min(max(n_final, 1), ntap))
    return summary.isel(tap=slice(ntap - n_final, ntap)), n_final


def nu_infinity_against_intensity(summary: xr.Dataset, fits: xr.Dataset, dim, n_final=10, cube=None,
                                  steady_sigma=None):
    """nu_inf per intensity: the steady state where it is reached, the fit elsewhere.

    Steady (SPEC: sigma(N_T) < 0.001 over enough taps): the ensemble sigma of nu is below
    the threshold at each of the last `n_final` taps (summary['steady'], or
    nu_sigma < steady_sigma when given).  Then nu_inf is the mean of nu_mean over those
    taps.  Its standard error: with `cube` (per-seed nu(..., seed, tap)), each seed's
    time average over the window, then sigma/sqrt(M-1) over seeds (this accounts for the
    tap-to-tap correlation exactly); without, the mean of the per-tap standard errors over
    the window (an upper bound for positively correlated taps).
    Elsewhere nu_inf is the fit's nu_inf (fits from `fit_dataset`); `source` says
    'steady', 'fit', 'fit_unidentifiable' (value kept, `reliable` False) or 'none'.
    The drift of nu_mean across the window (last minus first) is reported as a check.
    """
    window, n_final = _final_window(summary, n_final)
    if steady_sigma is None:
        steady_tap = window["steady"]
    else:
        steady_tap = window["nu_sigma"] < steady_sigma
    steady = steady_tap.all("tap")
    steady_mean = window["nu_mean"].mean("tap")
    if cube is not None:
        per_seed = cube["nu"].isel(tap=slice(cube.sizes["tap"] - n_final, cube.sizes["tap"])).mean("tap")
        # M counts every seed of the cube, and one seed gives error 0 rather than NaN (as always here)
        steady_err = standard_error(per_seed.std("seed", ddof=0), max(cube.sizes["seed"], 2))
        steady_mean = per_seed.mean("seed")
    else:
        steady_err = window["nu_stderr"].mean("tap")
    drift = window["nu_mean"].isel(tap=-1) - window["nu_mean"].isel(tap=0)
    steady, fits = xr.align(steady, fits, join="exact")
    fit_val, fit_err, ident = fits["nu_inf"], fits["nu_inf_err"], fits["identifiable"]
    has_fit = np.isfinite(fit_val)
    nu_inf = xr.where(steady, steady_mean, fit_val)
    err = xr.where(steady, steady_err, fit_err)
    src = np.where(steady.values, "steady",
                   np.where(has_fit.values, np.where(ident.values, "fit", "fit_unidentifiable"), "none"))
    reliable = steady | (has_fit & ident)
    tap0 = initial_state(summary)
    dims = list(steady.dims)
    coords = {d: steady[d] for d in dims}
    ds = xr.Dataset(coords=coords)
    ds["nu_inf"] = nu_inf.transpose(*dims).assign_attrs(units="1", long_name="asymptotic solids fraction nu_inf")
    ds["nu_inf_err"] = err.transpose(*dims).assign_attrs(units="1", long_name="standard error of nu_inf")
    ds["source"] = (dims, src.astype(str), {"units": "1",
                                            "long_name": "where nu_inf comes from: steady, fit, fit_unidentifiable, none"})
    ds["reliable"] = reliable.transpose(*dims).assign_attrs(
        units="1", long_name="steady state, or an identifiable fit")
    ds["steady"] = steady.transpose(*dims).assign_attrs(
        units="1", long_name=f"steady state: ensemble sigma below threshold at each of the last {n_final} taps")
    ds["drift"] = drift.transpose(*dims).drop_vars("tap", errors="ignore").assign_attrs(
        units="1", long_name=f"change of the ensemble mean over the last {n_final} taps")
    ds["nu0"] = tap0["nu_mean"].drop_vars("tap", errors="ignore").transpose(*dims).assign_attrs(
        units="1", long_name="initial solids fraction nu_0 (ensemble mean at tap 0)")
    ds["nu0_err"] = tap0["nu_stderr"].drop_vars("tap", errors="ignore").transpose(*dims).assign_attrs(
        units="1", long_name="standard error of nu_0")
    cov = xr.where(steady, 0.0, fits["cov_nu_inf_nu0"].fillna(0.0))
    ds["cov_nu_inf_nu0"] = cov.transpose(*dims).assign_attrs(
        units="1", long_name="covariance of nu_inf and nu_0 (fits: propagated; steady: taken as 0)")
    ds.attrs.update({"intensity_dim": dim, "n_final": n_final, "fit_model": fits.attrs.get("model", ""),
                     "steady_error": "per-seed window average" if cube is not None else "mean per-tap stderr"})
    return ds


@dataclass(frozen=True, eq=False)
class CriticalIntensity:
    """The intensity of the densest steady state (vertex of a weighted parabola)."""
    intensity: float
    error: float
    nu_max: float
    nu_max_err: float
    at_edge: bool          # the sampled maximum is at the first or last intensity
    reliable: bool
    reason: str
    n_points: int
    chi2_reduced: float
    coefficients: np.ndarray   # (a, b, c) of nu = a + b x + c x^2, x = intensity - x_ref
    covariance: np.ndarray
    x_ref: float

    def as_dict(self):
        return {"intensity": self.intensity, "error": self.error, "nu_max": self.nu_max,
                "nu_max_err": self.nu_max_err, "at_edge": self.at_edge, "reliable": self.reliable,
                "reason": self.reason, "n_points": self.n_points, "chi2_reduced": self.chi2_reduced}


def critical_intensity(intensity, nu_inf, nu_inf_err, half_window=2):
    """Location of the maximum of nu_inf(intensity), with its standard error.

    A parabola nu = a + b x + c x^2 (x = intensity - intensity at the sampled maximum) is
    fitted by weighted least squares (weights 1/err^2, absolute errors) to the sampled
    maximum and up to `half_window` points either side; the vertex x* = -b/(2c) and its
    error follow by first-order propagation of the coefficient covariance.  Flagged
    (reliable False) when the sampled maximum is at an edge of the sampled range, when
    the parabola opens upwards, when the vertex lies outside the fitted points, when its
    error exceeds the fitted range, or with fewer than 3 finite points.  Non-finite points are dropped."""
    x = np.asarray(intensity, dtype=float)
    y = np.asarray(nu_inf, dtype=float)
    s = np.asarray(nu_inf_err, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(s) & (s > 0)
    x, y, s = x[ok], y[ok], s[ok]
    order = np.argsort(x)
    x, y, s = x[order], y[order], s[order]
    nan3 = np.full(3, np.nan)
    if x.size < 3:
        return CriticalIntensity(np.nan, np.nan, np.nan, np.nan, True, False, "fewer than 3 finite points",
                                 int(x.size), np.nan, nan3, np.full((3, 3), np.nan), np.nan)
    i = int(np.argmax(y))
    reasons = []
    at_edge = i == 0 or i == x.size - 1
    if at_edge:
        reasons.append("maximum at the edge of the sampled range")
    lo = max(0, i - half_window)
    hi = min(x.size, i + half_window + 1)
    if hi - lo < 3:  # widen to three points
        lo, hi = (0, 3) if lo == 0 else (x.size - 3, x.size)
    xs, ys, ss = x[lo:hi], y[lo:hi], s[lo:hi]
    x_ref = float(x[i])
    u = xs - x_ref
    A = np.column_stack([np.ones_like(u), u, u * u]) / ss[:, None]
    coef, *_ = np.linalg.lstsq(A, ys / ss, rcond=None)
    cov = np.linalg.pinv(A.T @ A)
    resid = ys / ss - A @ coef
    dof = xs.size - 3
    chi2r = float(resid @ resid / dof) if dof > 0 else np.nan
    a, b, c = coef
    if c >= 0:
        reasons.append("parabola does not open downwards")
        xv = np.nan
        err = np.nan
        nu_max = nu_max_err = np.nan
    else:
        xv = -b / (2 * c)
        gx = np.array([0.0, -1.0 / (2 * c), b / (2 * c * c)])
        err = float(np.sqrt(gx @ cov @ gx))
        nu_max = a - b * b / (4 * c)
        gy = np.array([1.0, -b / (2 * c), b * b / (4 * c * c)])
        nu_max_err = float(np.sqrt(gy @ cov @ gy))
        if not (u[0] <= xv <= u[-1]):
            reasons.append("vertex outside the fitted points")
        if not err <= u[-1] - u[0]:
            reasons.append("vertex error larger than the fitted range")
        xv = xv + x_ref
    return CriticalIntensity(float(xv), float(err), float(nu_max), float(nu_max_err), bool(at_edge), not reasons,
                             "; ".join(reasons), int(xs.size), chi2r, coef, cov, x_ref)


def critical_intensity_dataset(nu_inf_ds: xr.Dataset, dim, half_window=2, reliable_only=True):
    """`critical_intensity` along `dim` of a `nu_infinity_against_intensity` dataset, for
    every value of its other dimensions; only reliable nu_inf values are used unless
    `reliable_only` is False."""
    others = [d for d in nu_inf_ds["nu_inf"].dims if d != dim]
    nu = nu_inf_ds["nu_inf"]
    err = nu_inf_ds["nu_inf_err"]
    if reliable_only and "reliable" in nu_inf_ds:
        nu = nu.where(nu_inf_ds["reliable"])
    nu = nu.transpose(*others, dim)
    err = err.transpose(*others, dim)
    shape = tuple(nu.sizes[d] for d in others)
    vals = {k: np.full(shape, np.nan) for k in ("critical", "critical_err", "nu_max", "nu_max_err")}
    flags = {"at_edge": np.zeros(shape, dtype=bool), "reliable": np.zeros(shape, dtype=bool)}
    reason = np.full(shape, "", dtype=object)
    x = nu[dim].values.astype(float)
    for idx in np.ndindex(*shape):
        r = critical_intensity(x, nu.values[idx], err.values[idx], half_window=half_window)
        vals["critical"][idx], vals["critical_err"][idx] = r.intensity, r.error
        vals["nu_max"][idx], vals["nu_max_err"][idx] = r.nu_max, r.nu_max_err
        flags["at_edge"][idx], flags["reliable"][idx], reason[idx] = r.at_edge, r.reliable, r.reason
    units = nu_inf_ds[dim].attrs.get("units", "1")
    ds = xr.Dataset(coords={d: nu_inf_ds[d] for d in others})
    ds["critical_intensity"] = (others, vals["critical"], {"units": units, "long_name": f"critical {dim} (maximum of nu_inf)"})
    ds["critical_intensity_err"] = (others, vals["critical_err"], {"units": units, "long_name": "its standard error"})
    ds["nu_max"] = (others, vals["nu_max"], {"units": "1", "long_name": "nu_inf at the critical intensity"})
    ds["nu_max_err"] = (others, vals["nu_max_err"], {"units": "1", "long_name": "its standard error"})
    ds["at_edge"] = (others, flags["at_edge"], {"units": "1", "long_name": "sampled maximum at the edge of the range"})
    ds["reliable"] = (others, flags["reliable"], {"units": "1", "long_name": "critical intensity determined"})
    ds["reason"] = (others, reason.astype(str), {"units": "1", "long_name": "why not reliable (empty when it is)"})
    ds.attrs.update({"intensity_dim": dim, "method": f"weighted parabola over the maximum +- {half_window} points"})
    return ds
