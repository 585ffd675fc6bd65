"""Ensemble cubes: realizations stacked over swept parameters and seeds.

`open_cube(files, points)` reads many realization files (one at a time, or lazily
with `lazy=True`: xarray's multi-file open, dask-backed) and stacks their per-tap
variables into arrays
with one dimension per swept parameter, then `seed`, then `tap`, e.g.
nu(gamma, seed, tap); realizations with fewer taps are padded with NaN.
`summarize` adds the ensemble mean, the population standard deviation
sigma = sqrt(<(nu - <nu>)^2>), the standard error of the mean sigma / sqrt(M - 1),
and the steady-state test sigma < 0.001.  The files are read through
analysis.store.reading.
"""
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from analysis.store.cf import units_attrs, units_of
from analysis.store.reading import EnsembleError, open_ensemble, read_series, status_of
from analysis.store.realization import RealizationFormatError

# the title of every ensemble cube, and so of every `taprelax pull` export
CUBE_TITLE = "taprelax ensemble cube: per-tap variables of realizations over swept parameters and seeds"

STEADY_SIGMA = 1e-3


def finished(files, table):
    """(files, table rows, missing) keeping the complete realizations; missing names the
    others, one line each: "path: status: reason"."""
    keep, missing = [], []
    for k, f in enumerate(files):
        try:
            status, reason = status_of(f)
        except (OSError, RealizationFormatError) as exc:
            status, reason = "unreadable", str(exc)
        if status == "complete":
            keep.append(k)
        else:
            missing.append(f"{f}: {status}: {reason}")
    if not keep:
        raise ValueError("no realization finished:\n" + "\n".join(missing))
    return [files[k] for k in keep], table.iloc[keep].reset_index(drop=True), missing


def open_cube(files, points, keys=None, with_profiles=True, lazy=False):
    """files[i] is the realization at points[i] = {dim: value, ..., "seed": s}; keys maps a
    dim to its dotted scene key (gamma: tap.gamma), for its long name and units;
    with_profiles and lazy as in analysis.store.reading.open_ensemble (EnsembleError: files
    that cannot be stacked)."""
    ds = open_ensemble(files, points, label=lambda ds, point: _name_points(ds, point, keys),
                       with_profiles=with_profiles, lazy=lazy)
    ds.attrs["title"] = CUBE_TITLE
    return ds


def series_cube(files, points, keys=None):
    """nu against time within taps, (swept..., seed, tap, sample), padded with NaN to the longest series."""
    pieces = [read_series(f) for f, _ in zip(files, points)]
    length = max(p.sizes["sample"] for p in pieces)
    padded = [p.pad(sample=(0, length - p.sizes["sample"])).assign_coords(sample=np.arange(length))
              .expand_dims({k: [v] for k, v in point.items()}) for p, point in zip(pieces, points)]
    out = xr.combine_by_coords(padded, combine_attrs="drop_conflicts")
    out["sample"].attrs.update(units="1", long_name="sample of nu within the tap (series_time gives its time)")
    return _name_points(out, points[0] if points else {}, keys)


def _name_points(ds, point, keys=None):
    """The swept coordinates and `seed` with long names (CF: every variable has one) and,
    where the scene schema gives them, units; keys maps a coordinate to its dotted scene
    key where the two differ (gamma: tap.gamma)."""
    from analysis.config.scene import key_units
    for k in point:
        if k == "seed":
            ds[k].attrs["long_name"] = "seed of the realization"
            continue
        key = (keys or {}).get(k, k)
        ds[k].attrs["long_name"] = f"swept scene parameter {key}"
        units = key_units(key)
        if units is not None:
            ds[k].attrs.update(units_attrs(units))
    return ds


def records(params):
    return [{k: (v.item() if isinstance(v, np.generic) else v) for k, v in row.items()}
            for row in params.to_dict("records")]   # keeps integer seeds integer


def swept_points(ds, swept):
    """(point, selection) for every combination of the swept coordinates present in ds,
    point = {dim: value}; one ({}, ds) when none is."""
    swept = [d for d in swept if d in ds.dims]
    if not swept:
        return [({}, ds)]
    stacked = ds.stack(_p=swept)
    points = [{d: stacked.isel(_p=k)[d].item() for d in swept} for k in range(stacked.sizes["_p"])]
    return [(point, ds.sel(point)) for point in points]


def point_label(point, names=None):
    """'gamma = 0.25, seed = 3' (names maps a dimension to the symbol shown for it)."""
    names = names or {}
    return ", ".join(f"{names.get(k, k)} = " + (f"{v:g}" if isinstance(v, (float, np.floating)) else str(v))
                     for k, v in point.items())


def cube(files, params: pd.DataFrame, keys=None, with_profiles=True):
    """open_cube with the points given as a table (one row per file, columns = dims)."""
    return open_cube(files, records(params), keys, with_profiles)


def initial_state(ds):
    """The tap-0 slice of ds (the initial state), or its first tap when tap 0 is not in it."""
    return ds.sel(tap=0) if 0 in ds["tap"].values else ds.isel(tap=0)


def standard_error(sigma, count):
    """The standard error of the mean over seeds, sigma / sqrt(M - 1), NaN where M < 2
    (sigma the population standard deviation of M seeds).  The one place it is
    computed; for xarray and numpy operands alike."""
    if isinstance(count, (xr.DataArray, xr.Dataset)):
        return sigma / np.sqrt((count - 1).where(count > 1))
    return sigma / np.sqrt(np.where(count > 1, count - 1, np.nan))


def seed_statistics(da: xr.DataArray):
    """(mean, sigma, stderr) over `seed`, NaN-aware: M is the number of seeds with a finite value.

    Where every seed holds the same value (a deterministic start, e.g. a crystal at tap 0)
    sigma is exactly 0, not the rounding of the mean (~1e-16), which a weighted fit would
    take as a point known to 1e-16."""
    sigma = da.std("seed", ddof=0)
    sigma = sigma.where(da.max("seed") != da.min("seed"), 0.0)
    return da.mean("seed"), sigma, standard_error(sigma, da.count("seed"))


def summarize(ds: xr.Dataset, variables=("nu", "coordination", "height", "nu_global")):
    """Mean, population sigma and standard error over `seed` of per-tap variables."""
    out = xr.Dataset(coords={k: v for k, v in ds.coords.items() if "seed" not in v.dims})
    m = ds.sizes["seed"]
    for v in variables:
        if v not in ds:
            continue
        units = units_of(ds[v].attrs)
        mean, sigma, stderr = seed_statistics(ds[v])
        out[f"{v}_mean"] = mean.assign_attrs(**units, long_name=f"ensemble mean of {v}")
        out[f"{v}_sigma"] = sigma.assign_attrs(**units, long_name=f"population standard deviation of {v} over seeds")
        out[f"{v}_stderr"] = stderr.assign_attrs(
            **units, long_name=f"standard error of the mean of {v}")
    out["n_realizations"] = ds["nu"].count("seed").assign_attrs(long_name="realizations with this tap")
    out["steady"] = (out["nu_sigma"] < STEADY_SIGMA).assign_attrs(
        long_name=f"steady-state test: sigma(nu) < {STEADY_SIGMA}")
    out.attrs.update(n_seeds=m, model=ds.attrs.get("model", ""))
    return out.compute()


def pull(catalog, sweep, where=None):
    """The ensemble cube of a sweep's complete realizations in the catalog."""
    from analysis.store.catalog import CatalogError
    damaged = catalog.realizations(sweep=sweep, status=["missing", "modified"], where=where)
    if len(damaged):
        raise CatalogError(f"{len(damaged)} realization file(s) of sweep '{sweep}' are {damaged['status'][0]} "
                           f"(first: {damaged['path'][0]}): rerun the workflow to rebuild them, "
                           "or leave them out with --where")
    df = catalog.realizations(sweep=sweep, status="complete", where=where)
    if not len(df):
        raise CatalogError(f"no complete realizations of sweep '{sweep}' match {where or {}} in {catalog.path}")
    missing = [p for p in df["path"] if not Path(p).is_file()]
    if missing:
        raise CatalogError(f"{len(missing)} realization file(s) of sweep '{sweep}' listed as complete are gone "
                           f"(first: {missing[0]}): run `taprelax catalog --sync` and rerun the workflow")
    from analysis.store.catalog import sha256
    changed = [p for p, c in zip(df["path"], df["checksum"]) if c and sha256(p) != c]
    if changed:
        raise CatalogError(f"{len(changed)} realization file(s) of sweep '{sweep}' differ from the SHA-256 the catalog "
                           f"recorded when they were written (modified or truncated; first: {changed[0]}): rerun the "
                           "workflow, which sets them aside and rebuilds them, or leave them out with --where")
    from analysis.config.sweep import column_names
    swept = catalog.points(df["path"])
    points, keys = [], {}
    for path, seed in zip(df["path"], df["seed"]):
        columns = column_names(list(swept[path]))     # the workflow's names: settle_delta0 beside pour_delta0
        point = {columns[k]: v for k, v in swept[path].items()}
        point["seed"] = int(seed)
        points.append(point)
        keys.update({c: k for k, c in columns.items()})
    try:
        return open_cube(list(df["path"]), points, keys).load()
    except EnsembleError as exc:
        raise CatalogError(f"sweep '{sweep}': its realizations cannot be stacked into one cube: {exc} "
                           "(pull them in parts with --where)") from exc
