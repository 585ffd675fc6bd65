"""Figure-ready datasets, one per analysis a sweep asks for.

Each `product_<kind>(ensemble, swept, ...)` takes an ensemble dataset (the
per-seed cube plus its summary, written by the `aggregate` rule) and returns
the xarray Dataset a figure is drawn from, with named dimensions, units and the
key numbers (fits, regressions, the critical intensity) as variables and
attributes.  The figures (analysis/present/figures.py) draw only from these
datasets, so a user can redraw them in their own style.  Which product, figure
and report section make up each analysis kind: analysis/present/kinds.py.
"""
import numpy as np
import xarray as xr

from analysis.stats import fits as F
from analysis.stats import intensity as I
from analysis.stats import microstructure as M
from analysis.stats.ensemble import point_label, summarize, swept_points
from analysis.store.cf import attr_name
from analysis.store.reading import last_tap, read_dataset

SUMMARY_SUFFIXES = ("_mean", "_sigma", "_stderr")


def summary_of(ens):
    keep = [v for v in ens.data_vars if v.endswith(SUMMARY_SUFFIXES) or v in ("n_realizations", "steady")]
    ds = ens[keep]
    unused = [d for d in ds.dims if not any(d in ds[v].dims for v in keep)]
    return ds.drop_dims(unused)


def cube_of(ens):
    return ens[[v for v in ens.data_vars if "seed" in ens[v].dims]]


def _profile_taps(ens, taps=None):
    """Profile taps to show: the ones asked for, else about 0, n/10, n/3 and n; each the
    nearest tap whose profiles were kept (observe.profiles)."""
    kept = ens["profile_tap"].values if "profile_tap" in ens.dims else ens["tap"].values
    n = int(kept.max())
    wanted = [t for t in taps if t <= n] if taps else [0, n // 10, n // 3, n]
    return sorted({int(kept[np.abs(kept - t).argmin()]) for t in wanted})


def product_nu_vs_tap(ens, swept, **_):
    ds = summary_of(ens)[["nu_mean", "nu_sigma", "nu_stderr", "n_realizations", "steady"]]
    ds.attrs = {"title": "ensemble mean solids fraction against tap number", **ens.attrs}
    return ds


def _with_abscissa(ds, ens, swept, abscissa):
    """ds with the coordinate `abscissa` (analysis.stats.intensity.abscissa) over the swept
    dimensions, and attrs["abscissa"] naming what the figures put on their x axis (the
    first swept parameter unless asked otherwise)."""
    name = abscissa or swept[0]
    if name not in ds.dims:
        x = I.abscissa(ens, name, [d for d in swept if d in ds.dims])
        ds = ds.assign_coords({name: x.drop_vars([c for c in x.coords if c not in x.dims])})
    ds.attrs["abscissa"] = name
    return ds


def product_nu_vs_parameter(ens, swept, abscissa=None, **_):
    """<nu> of the initial state (tap 0) and of the last tap against the first swept parameter
    (e.g. the poured solids fraction against friction), or against the intensity `abscissa`
    (any of analysis.stats.intensity.abscissa's names, e.g. epsilon or lift_energy)."""
    if not swept:
        raise ValueError("nu_vs_parameter needs a swept parameter")
    s = summary_of(ens)
    last = int(s["tap"].max())
    ds = xr.Dataset({f"{v}_{which}": s[f"nu_{v}"].sel(tap=t, drop=True)
                     for v in ("mean", "stderr", "sigma") for which, t in (("initial", 0), ("final", last))})
    for v in ds.data_vars:
        ds[v].attrs.update(units="1", long_name=v.replace("_", " ") + (f" (tap {last})" if "final" in v else " (tap 0)"))
    ds.attrs = {"title": "ensemble solids fraction against the swept parameter", "final_tap": last}
    return _with_abscissa(ds, ens, swept, abscissa)


def _fit_both(summary, dim):
    out = []
    for model, prefix in (("kww", "kww_"), ("inverse_log", "invlog_")):
        fd = F.fit_dataset(summary, dim, model)
        curves = F.model_curves(fd, summary["tap"].values)
        fd = fd.drop_dims([d for d in ("param", "param_") if d in fd.dims])
        fd = fd.rename({v: prefix + v for v in fd.data_vars})
        fd[prefix + "curve"] = curves
        out.append(fd)
    return out


def _kww_fit(kww):
    """The KWW fit of `_fit_both` under the names `fit_dataset` gives them (no prefix, no curve)."""
    return kww.drop_vars("kww_curve").rename({v: v[len("kww_"):] for v in kww.data_vars if v != "kww_curve"})


def product_fits(ens, swept, n_final=None, abscissa=None, **_):
    """KWW and inverse-log fits per swept point, nu_inf per point and the critical intensity:
    the maximum of nu_inf against the first swept parameter, or against `abscissa` (any of
    analysis.stats.intensity.abscissa's names, e.g. epsilon, Gamma or lift_energy)."""
    summary = summary_of(ens)
    dim = swept[0] if swept else None
    if abscissa and swept and abscissa not in swept:
        I.abscissa(ens, abscissa, swept)          # an unknown abscissa fails before the fits run
    if dim is None:
        summary = summary.expand_dims(point=[0])
        ens = ens.expand_dims(point=[0])
        dim = "point"
    kww, invlog = _fit_both(summary, dim)
    ntap = summary.sizes["tap"]
    n_final = n_final or max(2, min(10, ntap // 4))
    kww_for_inf = _kww_fit(kww)
    nu_inf = I.nu_infinity_against_intensity(summary, kww_for_inf, dim, n_final=n_final, cube=cube_of(ens))
    ds = xr.merge([summary[["nu_mean", "nu_stderr"]], kww, invlog, nu_inf], compat="override", join="outer",
                  combine_attrs="override")   # keeps each variable's units and long_name; ds.attrs set below
    ds.attrs = {"title": "KWW and inverse-log fits of <nu>(n); nu_inf against intensity",
                "intensity_dim": dim, "n_final": n_final, "model": ens.attrs.get("model", "")}
    ds = _with_abscissa(ds, ens, swept or [dim], abscissa if swept else None)
    if ds.sizes.get(dim, 0) >= 3 and dim in swept and not [d for d in swept if d != dim] and dim not in I.BED_SIZE:
        # with other swept parameters (e.g. initial.state) the figure shows one series each;
        # against a bed size a maximum of nu_inf is no critical intensity
        x = ds[ds.attrs["abscissa"]].values
        ok = ds["reliable"].values.astype(bool)      # only steady states and identifiable fits
        crit = I.critical_intensity(x[ok], ds["nu_inf"].values[ok], ds["nu_inf_err"].values[ok])
        # the densest state reached after the taps run, which needs no extrapolation
        last = summary["nu_mean"].isel(tap=-1)
        final = I.critical_intensity(x, last.values, summary["nu_stderr"].isel(tap=-1).values)
        for prefix, c in (("critical_intensity", crit), ("densest_after_last_tap", final)):
            for k, v in c.as_dict().items():
                ds.attrs[attr_name(f"{prefix}.{k}")] = int(v) if isinstance(v, (bool, np.bool_)) else v
    ds["nu_last_mean"] = summary["nu_mean"].isel(tap=-1, drop=True).assign_attrs(
        units="1", long_name=f"ensemble mean nu at the last tap ({int(summary['tap'].max())})")
    ds["nu_last_stderr"] = summary["nu_stderr"].isel(tap=-1, drop=True).assign_attrs(
        units="1", long_name="its standard error")
    return ds


def product_profiles(ens, swept, taps=None, **_):
    cube = cube_of(ens)
    taps = _profile_taps(ens, taps)
    prof = M.ensemble_profiles(cube, taps)
    if "tap" in prof.dims:
        prof = prof.rename({"tap": "profile_tap"})
    nbar_map = M.profile_map(cube, "n_bar")
    if "tap" in nbar_map.dims:
        nbar_map = nbar_map.rename({"tap": "map_tap"})
    else:
        nbar_map = nbar_map.rename({"profile_tap": "map_tap"})
    nbar_map = nbar_map.rename({v: f"map_{v}" for v in nbar_map.data_vars})
    ds = xr.merge([prof, nbar_map], combine_attrs="override")   # variables keep units and long_name
    top = float(ens["height_mean"].max()) + 1.0 if "height_mean" in ens else None
    if top:
        ds = ds.sel(y=ds["y"] <= top)
    ds.attrs = {"title": "ensemble profiles nu(y), n_bar(y) and the (tap x y) map of n_bar"}
    return ds


def product_coordination(ens, swept, **_):
    cube = cube_of(ens)
    points, line = M.coordination_against_nu(cube)
    dist = M.contact_distribution(cube, taps=_profile_taps(ens, [int(ens["tap"].max())]))
    dist = dist.rename({v: f"distribution_{v}" for v in dist.data_vars})
    ds = xr.merge([points, dist], combine_attrs="override")
    ds.attrs = {"title": "<N_c> against nu (weighted regression) and the contact-number distribution",
                **{attr_name(f"fit.{k}"): (float(v) if np.ndim(v) == 0 else np.asarray(v))
                   for k, v in line.as_dict().items() if not isinstance(v, str)}}
    return ds


def _voronoi_states(realization, snapshot, **kw):
    """Cells of the bed as first stored (the snapshot asked for, else the first one: the
    poured bed) and after the last tap (the final positions), each with its tap in attrs."""
    from analysis.stats.voronoi import snapshot_cells   # freud only where Voronoi is asked for
    first = snapshot_cells(realization, snapshot, **kw)
    states = [first]
    if last_tap(realization) != first.attrs["tap"]:
        states.append(snapshot_cells(realization, "last", **kw))
    return states


def product_voronoi(ens, swept, realization_files=(), points=(), snapshot=None, floor_margin=2.0,
                    surface_margin=2.0, **_):
    """Voronoi neighbour and free-volume distributions, pooled over the seeds of each swept
    point, at two states along `voronoi_tap`: the bed as first stored (`snapshot`, default
    the first snapshot, i.e. the poured bed) and after the last tap (the final positions)."""
    from analysis.stats.voronoi import distributions
    groups = {}
    for path, point in zip(realization_files, points):
        key = tuple(point[d] for d in swept)
        r = read_dataset(path)
        for cells in _voronoi_states(r, snapshot, floor_margin=floor_margin, surface_margin=surface_margin):
            groups.setdefault((key, int(cells.attrs["tap"])), []).append(cells)
    if not groups:
        raise ValueError("voronoi needs at least one finished realization")
    free = np.concatenate([c["free_volume"].values[c["included"].values] for cs in groups.values() for c in cs])
    # one support for all points; Sturges (log2 n + 1 bins) keeps tens of cells per bin for the few
    # hundred cells of a small bed, where Freedman-Diaconis bins are mostly noise
    bins = np.histogram_bin_edges(free, bins="sturges") if free.size > 1 else None
    pieces, stats = [], {}
    for (key, tap), cells in groups.items():
        ds, fit = distributions(cells, free_volume_bins=bins)
        stats[(key, tap)] = {**fit.as_dict(), "mean_free_volume": ds.attrs["mean_free_volume"],
                             "mean_free_volume_err": ds.attrs["mean_free_volume_err"]}
        ds.attrs = {}
        pieces.append(ds.expand_dims({**{d: [v] for d, v in zip(swept, key)}, "voronoi_tap": [tap]}))
    k = np.arange(min(int(p["neighbours"].min()) for p in pieces), max(int(p["neighbours"].max()) for p in pieces) + 1)
    pieces = [p.reindex(neighbours=k, fill_value=0.0) for p in pieces]   # one support for all points
    # variables keep units and long_name; the first piece's attributes are not the dataset's
    ds = xr.combine_by_coords(pieces, combine_attrs="override", data_vars="all")
    ds.attrs = {}
    for d in swept:
        ds[d].attrs.update(ens[d].attrs if ens is not None and d in ens.coords else {})
    dims = list(swept) + ["voronoi_tap"]
    shape = [ds.sizes[d] for d in dims]
    index = {d: list(ds[d].values) for d in dims}
    names = {"mean": ("1", "mean of the normal fit to P(neighbours)"),
             "mean_err": ("1", "its standard error"),
             "sigma": ("1", "width of the normal fit to P(neighbours)"),
             "sigma_err": ("1", "its standard error"),
             "r_squared": ("1", "R^2 of the normal fit"),
             "sample_mean": ("1", "mean number of Voronoi neighbours of the included cells"),
             "sample_mean_err": ("1", "its standard error (cells taken as independent)"),
             "n_cells": ("1", "cells clear of the margins, pooled over seeds"),
             "mean_free_volume": ("d^3", "mean free volume of the included cells"),
             "mean_free_volume_err": ("d^3", "its standard error (cells taken as independent)")}
    for name, (units, long_name) in names.items():
        values = np.full(shape, np.nan)
        for (key, tap), st in stats.items():
            idx = tuple(index[d].index(v) for d, v in zip(dims, key + (tap,)))
            values[idx] = st[name]
        var = name if name.startswith("mean_free") else f"normal_{name}"
        ds[var] = (dims, values, {"units": units, "long_name": long_name})
    ds["voronoi_tap"].attrs.update(units="1", long_name="tap of the analysed bed (0: as poured; last: after the last tap)")
    ds.attrs["title"] = ("Voronoi neighbours and free volume of the bed as poured and after the last tap "
                         "(floor mirrored, margins excluded)")
    ds.attrs.update(floor_margin=floor_margin, surface_margin=surface_margin)
    return ds


def product_portrait(ens, swept, **_):
    from analysis.stats.portrait import improvement_portrait
    if len(swept) < 2:
        raise ValueError("a portrait needs two swept parameters (e.g. amplitude_over_d and frequency)")
    summary = summary_of(ens)
    kww, _ = _fit_both(summary, swept[0]) if ens.sizes["tap"] > 6 else (None, None)
    fits = None if kww is None else _kww_fit(kww)
    ds = improvement_portrait(summary, swept[:2], fits=fits, n_final=1 if ens.sizes["tap"] <= 6 else 5,
                              cube=cube_of(ens))
    ds.attrs["title"] = "improvement (nu_inf - nu_0)/nu_0 over the swept drive parameters"
    return ds


def product_nu_vs_time(ens, swept, **_):
    if "series_nu" not in ens:
        raise ValueError("nu_vs_time needs record.nu_time_series: true in the scene (DEM)")
    ds = ens[["series_time", "series_nu"]]
    ds["series_nu_mean"] = ds["series_nu"].mean("seed").assign_attrs(units="1", long_name="ensemble mean")
    ds["series_nu_sigma"] = ds["series_nu"].std("seed", ddof=0).assign_attrs(
        units="1", long_name="population standard deviation over seeds")
    ds.attrs = {"title": "bulk solids fraction against simulated time within taps"}
    return ds


def comparison(datasets, swept_by_sweep):
    """One figure-ready dataset overlaying the <nu>(n) of several sweeps: every (sweep, point)
    becomes a `curve` with its label, on the taps all of them share."""
    pieces = []
    for name, ds in datasets.items():
        swept = [d for d in swept_by_sweep[name] if d in ds.dims]
        stacked = ds[["nu_mean", "nu_stderr"]].stack(curve=swept) if swept else ds[["nu_mean", "nu_stderr"]].expand_dims(curve=[0])
        labels = [f"{name}: " + point_label(point) for point, _ in swept_points(ds, swept)]
        stacked = stacked.drop_vars([c for c in stacked.coords if c not in ("tap",)])
        pieces.append(stacked.assign_coords(curve=labels))
    ntap = min(p.sizes["tap"] for p in pieces)
    out = xr.concat([p.isel(tap=slice(0, ntap)) for p in pieces], dim="curve")
    out["curve"].attrs["long_name"] = "sweep and swept point"
    out.attrs["title"] = "ensemble mean solids fraction of several sweeps"
    return out


def ensemble_dataset(cube, analyses, series=None):
    """The aggregate: per-seed variables the analyses need, plus mean, sigma, stderr over seeds
    (and the time series within taps, `series`, when nu_vs_time is asked for)."""
    wanted_profiles = bool({"profiles", "coordination"} & set(analyses))
    drop = []
    if not wanted_profiles:
        drop += ["nu_profile", "n_bar", "coordination_distribution"]
    if "nu_vs_time" not in analyses:
        drop += ["series_time", "series_nu"]
    cube = cube.drop_vars([v for v in drop if v in cube])
    cube = cube.drop_dims([d for d in ("y", "n_contacts", "sample", "profile_tap") if d in cube.dims and
                           not any(d in cube[v].dims for v in cube.data_vars)])
    summary = summarize(cube)
    parts = [cube, summary] + ([series] if series is not None and "nu_vs_time" in analyses else [])
    out = xr.merge(parts, combine_attrs="override", join="outer")
    out.attrs["title"] = "taprelax ensemble: per-seed variables and their mean, sigma and standard error over seeds"
    return out
