"""The criterion for the default n = t_c/dt and its check (`defaults_check`)."""
import math

import numpy as np
import xarray as xr


def defaults_check(collisions: xr.Dataset, bed: xr.Dataset = None, restitution_tol=1e-3, default_n=25,
                   ensemble_size=20):
    """The criterion that justifies the default dt = t_c/n, checked on the measurements.

    (a) every head-on restitution error (sphere-sphere and sphere-floor, worst entry
        phase) is below restitution_tol;
    (b) the tapped bed's ensemble-mean dt bias |<nu(n)> - <nu(n_ref)>| is below the
        standard error of <nu> of a production ensemble of `ensemble_size` seeds
        (spread / sqrt(ensemble_size)), where the bed study includes n.
    Returns a one-row-per-n Dataset with the two tests, and the attribute
    `least_n_meeting` (smallest measured n meeting both, NaN if none)."""
    n = collisions.n.values
    head = [c for c in collisions.case.values if c.startswith("head_on")]
    rest = collisions.error.sel(case=head, quantity="restitution").max("case").values
    ok_a = rest < restitution_tol
    ok_b = np.ones(n.size, bool)
    bias = np.full(n.size, np.nan)
    limit = np.full(n.size, np.nan)
    if bed is not None:
        spread = float(bed.nu_spread.isel(n=-1)) if bed.seed.size > 1 else math.nan
        for k, v in enumerate(n):
            if v in bed.n.values:
                bias[k] = float(bed.nu_bias.sel(n=v))
                limit[k] = spread / math.sqrt(ensemble_size)
                ok_b[k] = abs(bias[k]) < limit[k] if np.isfinite(limit[k]) else True
            elif v < bed.n.values.min():
                ok_b[k] = False          # not measured below the coarsest bed run: not accepted
    both = ok_a & ok_b
    least = float(n[both].min()) if both.any() else math.nan
    # the criterion needs (a) at every n >= the chosen one, not just at it
    monotone = np.array([ok_a[k:].all() for k in range(n.size)]) & ok_b
    least_mono = float(n[monotone].min()) if monotone.any() else math.nan
    return xr.Dataset(
        {"restitution_error": ("n", rest, {"units": "1", "long_name": "largest head-on restitution error"}),
         "restitution_ok": ("n", ok_a.astype(np.int8), {"units": "1", "long_name": f"restitution error < {restitution_tol}"}),
         "bed_bias": ("n", bias, {"units": "1", "long_name": "ensemble-mean nu bias against the finest n"}),
         "bed_bias_limit": ("n", limit, {"units": "1", "long_name": f"standard error of <nu> for {ensemble_size} seeds"}),
         "bed_ok": ("n", ok_b.astype(np.int8), {"units": "1", "long_name": "|bias| below the ensemble standard error"}),
         "wall_time": ("n", collisions.wall_time.mean("case").values, {"units": "s", "long_name": "mean collision wall time"})},
        coords={"n": ("n", n, {"long_name": "dt = t_c / n"})},
        attrs={"criterion": f"(a) head-on restitution error < {restitution_tol} at this n and every finer one; "
                            f"(b) tapped-bed mean nu bias < spread/sqrt({ensemble_size})",
               "default_n": default_n, "least_n_meeting": least_mono,
               "least_n_meeting_pointwise": least,
               "default_meets": int(default_n in n and bool(monotone[list(n).index(default_n)]))})
