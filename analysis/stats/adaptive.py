"""Adaptive ensembles: add seeds to a swept point until its standard error meets a target.

A sweep's `seeds: {min, max, batch, until: {standard_error, of, at}}` runs `min` seeds per
point (round 0), then rounds of `batch` more seeds, only at the points whose target does
not hold, up to `max`.  After each round a decision (this module) reads the point's
realization files and states the error reached; the workflow (Snakemake checkpoints,
workflow/rules/adaptive.smk) asks for the next round only where the decision says so.

The quantity whose standard error is the target (`of`):
- `nu`: nu at the last tap (`at: last_tap`, the only choice);
- `{mean_last: K}`: the mean of nu over the last K taps of each seed;
- `nu_inf`: nu_inf of a KWW fit to the ensemble mean (analysis.stats.fits), whose
  parameter uncertainty is the error; a fit that fails or is not identifiable counts
  as unmet.
Standard errors are those of the rest of the project (analysis.stats.ensemble:
population sigma / sqrt(M - 1)).  A seed once run is kept: a decision also asks for the
next round when that round's files exist already, so raising `taps` continues every
seed that exists."""
import math

import numpy as np
import xarray as xr

from analysis.config.sweep import rounds  # noqa: F401  (the seeds of each round)
from analysis.stats.ensemble import standard_error
from analysis.store.reading import complete_per_tap


def describe(until):
    of = until.get("of", "nu")
    what = f"mean of nu over the last {of['mean_last']} taps" if isinstance(of, dict) else (
        "fitted nu_inf (KWW)" if of == "nu_inf" else "nu at the last tap")
    return f"standard error of the {what} <= {until['standard_error']:g}"


def quantity_error(nu, taps, until):
    """The standard error of the target quantity over seeds; nu is (seeds, taps) over `taps`."""
    of = until.get("of", "nu")
    m = nu.shape[0]
    if isinstance(of, dict):
        k = int(of["mean_last"])
        values = nu[:, -k:].mean(axis=1)
    elif of == "nu_inf":
        from analysis.stats.fits import fit_kww
        mean, sigma = nu.mean(axis=0), nu.std(axis=0)
        stderr = standard_error(sigma, np.full(sigma.shape, m))
        try:
            fit = fit_kww(np.asarray(taps, dtype=float), mean, stderr)
        except (ValueError, RuntimeError, np.linalg.LinAlgError):
            return math.inf
        if not fit.success or not fit.identifiable:
            return math.inf
        err = fit.error("nu_inf")
        return err if math.isfinite(err) else math.inf
    else:
        values = nu[:, -1]
    return float(standard_error(np.std(values), m))


def decide(files, until, max_seeds, next_exist=False):
    """The decision after a round: {seeds, error, met, hit_max, more, core_hours, files}."""
    nus, taps, wall, used = [], None, 0.0, []
    for f in files:
        per_tap = complete_per_tap(f, ("nu", "wall_time"))
        if per_tap is None:
            continue
        nus.append(per_tap["nu"].astype(float))
        taps = per_tap["tap"]
        wall += float(per_tap["wall_time"].sum())
        used.append(str(f))
    m = len(nus)
    error = quantity_error(np.array(nus), taps, until) if m >= 2 else math.inf
    if not math.isfinite(error):
        error = math.inf
    met = bool(error <= until["standard_error"])
    hit_max = len(files) >= max_seeds and not met
    more = (not met or next_exist) and len(files) < max_seeds
    return {"seeds": m, "seeds_run": len(files), "error": float(error), "target": float(until["standard_error"]),
            "met": met, "hit_max": bool(hit_max), "more": bool(more), "core_hours": wall / 3600.0,
            "files": used, "files_run": [str(f) for f in files], "until": describe(until)}


def read_points(paths):
    """(point decisions, the realization files they used, in order) from a sweep's point files."""
    import yaml
    points, files = [], []
    for p in paths:
        with open(p) as fh:
            d = yaml.safe_load(fh)
        points.append(d)
        files += [f for f in d["files_run"]]
    return points, files


VARIABLES = {"adaptive_seeds": ("1", "seeds the point used (adaptive ensemble)"),
             "adaptive_error": ("1", "standard error the point reached (inf: not enough seeds or no fit)"),
             "adaptive_target": ("1", "standard error the point was asked to reach"),
             "adaptive_met": ("1", "1 if the point met its target"),
             "adaptive_hit_max": ("1", "1 if the point stopped at max seeds without meeting its target (flagged)"),
             "adaptive_core_hours": ("h", "core-hours of wall time of the point's realizations")}


def point_variables(ens, points, swept):
    """The ensemble dataset with the per-point adaptive variables over the swept dimensions."""
    import pandas as pd
    rows = []
    for d in points:
        rows.append({**{c: v for c, v in d["point_values"].items()},
                     "adaptive_seeds": d["seeds"], "adaptive_error": d["error"], "adaptive_target": d["target"],
                     "adaptive_met": int(d["met"]), "adaptive_hit_max": int(d["hit_max"]),
                     "adaptive_core_hours": d["core_hours"]})
    df = pd.DataFrame(rows)
    if swept:
        extra = df.set_index(swept).to_xarray()
    else:
        extra = xr.Dataset({k: ((), df[k].iloc[0]) for k in VARIABLES})
    for k, (units, long_name) in VARIABLES.items():
        extra[k].attrs.update(units=units, long_name=long_name)
    ens = ens.merge(extra[list(VARIABLES)], join="left")
    ens.attrs["adaptive_target"] = points[0]["until"]
    ens.attrs["adaptive_points_hit_max"] = sum(int(d["hit_max"]) for d in points)
    return ens
