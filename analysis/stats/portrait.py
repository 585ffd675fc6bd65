"""Phase portraits of the improvement (nu_inf - nu_0) / nu_0 over two swept parameters.

E.g. over (amplitude_over_d, frequency) for continuous vibration or (Gamma, frequency) for
tap sweeps.  nu_inf per parameter point comes from `analysis.stats.intensity.nu_infinity_against_intensity`
(steady state where reached, the fit elsewhere) when fits are given, or from the mean over
the final taps otherwise; nu_0 is the ensemble mean at tap 0.

Errors.  First-order propagation, I = nu_inf / nu_0 - 1:
var I = var(nu_inf)/nu_0^2 + nu_inf^2 var(nu_0)/nu_0^4 - 2 nu_inf cov(nu_inf, nu_0)/nu_0^3,
with cov(nu_inf, nu_0) from the fit's propagation of nu_0 (zero for steady means, which is
exact only if tap 0 and the final taps were independent).  Given the per-seed `cube`
instead, the window-mean improvement is computed seed by seed and its standard error over
seeds accounts for every correlation (used for steady/final-window points).
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from simcore.dem.params import STANDARD_GRAVITY as G

from analysis.stats.ensemble import initial_state, seed_statistics
from analysis.stats.intensity import nu_infinity_against_intensity


def improvement(nu_inf, nu_inf_err, nu0, nu0_err, cov=0.0):
    """(I, I_err) for I = (nu_inf - nu0)/nu0, first-order propagation with cov(nu_inf, nu0)."""
    I = (nu_inf - nu0) / nu0
    var = nu_inf_err ** 2 / nu0 ** 2 + nu_inf ** 2 * nu0_err ** 2 / nu0 ** 4 - 2 * nu_inf * cov / nu0 ** 3
    return I, np.sqrt(var)


def _final_window_per_seed(cube, n_final):
    ntap = cube.sizes["tap"]
    window = cube["nu"].isel(tap=slice(ntap - n_final, ntap)).mean("tap")
    nu0 = initial_state(cube["nu"])
    per_seed = ((window - nu0) / nu0).drop_vars("tap", errors="ignore")
    mean, _, se = seed_statistics(per_seed)
    return mean, se


def improvement_portrait(summary: xr.Dataset, dims, fits: xr.Dataset | None = None, n_final=10,
                         cube: xr.Dataset | None = None):
    """Improvement (nu_inf - nu_0)/nu_0 over the two swept dimensions `dims`.

    With `fits` (from `analysis.stats.fits.fit_dataset` on the same summary): nu_inf from steady
    states where reached, from the fits elsewhere, with `source` and `reliable` carried over.
    Without: nu_inf is the mean over the last `n_final` taps (source 'final_taps', reliable
    where the steady test holds).  `cube` (per seed) refines the errors of window means."""
    dims = tuple(dims)
    if len(dims) != 2 or any(d not in summary["nu_mean"].dims for d in dims):
        raise ValueError(f"dims must be two dimensions of nu_mean {summary['nu_mean'].dims}, got {dims}")
    if fits is not None:
        nu = nu_infinity_against_intensity(summary, fits, dims[0], n_final=n_final, cube=cube)
        from_window = nu["source"] == "steady"
    else:
        ntap = summary.sizes["tap"]
        n_final = int(min(n_final, ntap))
        window = summary.isel(tap=slice(ntap - n_final, ntap))
        tap0 = initial_state(summary)
        nu = xr.Dataset({
            "nu_inf": window["nu_mean"].mean("tap"),
            "nu_inf_err": window["nu_stderr"].mean("tap"),
            "nu0": tap0["nu_mean"].drop_vars("tap", errors="ignore"),
            "nu0_err": tap0["nu_stderr"].drop_vars("tap", errors="ignore"),
            "steady": window["steady"].all("tap"),
        })
        nu["cov_nu_inf_nu0"] = xr.zeros_like(nu["nu_inf"])
        nu["source"] = (nu["nu_inf"].dims, np.full(nu["nu_inf"].shape, "final_taps"))
        nu["reliable"] = nu["steady"]
        from_window = xr.ones_like(nu["steady"], dtype=bool)
    I, I_err = improvement(nu["nu_inf"], nu["nu_inf_err"], nu["nu0"], nu["nu0_err"], nu["cov_nu_inf_nu0"])
    if cube is not None:
        I_seed, I_seed_err = _final_window_per_seed(cube, n_final)
        I = xr.where(from_window, I_seed, I)
        I_err = xr.where(from_window, I_seed_err, I_err)
    others = [d for d in I.dims if d not in dims]
    order = list(dims) + others
    ds = xr.Dataset(coords={d: summary[d] for d in order})
    ds["improvement"] = I.transpose(*order).assign_attrs(units="1", long_name="improvement (nu_inf - nu_0) / nu_0")
    ds["improvement_err"] = I_err.transpose(*order).assign_attrs(units="1", long_name="standard error of the improvement")
    for v, ln in [("nu_inf", "asymptotic solids fraction nu_inf"), ("nu_inf_err", "standard error of nu_inf"),
                  ("nu0", "initial solids fraction nu_0"), ("nu0_err", "standard error of nu_0")]:
        ds[v] = nu[v].transpose(*order).assign_attrs(units="1", long_name=ln)
    ds["source"] = nu["source"].transpose(*order).assign_attrs(units="1", long_name="where nu_inf comes from")
    ds["reliable"] = nu["reliable"].transpose(*order).assign_attrs(
        units="1", long_name="nu_inf from a steady state or an identifiable fit")
    for d in order:
        ds[d].attrs.setdefault("units", "1")
        ds[d].attrs.setdefault("long_name", str(d))
    ds.attrs.update({"portrait": f"improvement over ({dims[0]}, {dims[1]})", "n_final": n_final,
                     "nu_inf_from": "steady states and fits" if fits is not None else f"mean over the last {n_final} taps"})
    return ds


def add_gamma_coordinate(ds: xr.Dataset, amplitude_dim, frequency_dim, d, g=G):
    """Add the dimensionless intensity Gamma = a (2 pi f)^2 / g as a 2-d coordinate, for a
    portrait over (a/d, f): a = (a/d) d with d in metres, f in Hz."""
    gamma = ds[amplitude_dim] * d * (2 * np.pi * ds[frequency_dim]) ** 2 / g
    return ds.assign_coords(Gamma=gamma.assign_attrs(units="1", long_name="intensity Gamma = a (2 pi f)^2 / g"))
