"""Voronoi analysis of a bed snapshot (freud-analysis, which wraps voro++).

Geometry.  Positions in units of d, y above the floor, x and z periodic over L_x, L_z.
freud boxes are periodic in every direction, so the flat floor is honoured exactly by
a mirror construction: every sphere (x, y, z) gets an image (x, -y, z), the box is
2H high and periodic in y (H = highest centre + `top_gap`), and the first N cells are
the real ones.  The bisector of a sphere and its own mirror image
is the floor plane y = 0, and (periodically) the plane y = H, so the real cells tile the
slab 0 <= y <= H exactly; a cell's faces shared with mirror images lie on these two
planes and are counted as `wall_faces`, not as neighbours.

Per sphere: the number of Voronoi neighbours (faces shared with other spheres; faces
smaller than `min_face_area`, default 1e-6 d^2, are numerical slivers of degenerate
vertices and are dropped), the cell volume and the free volume (cell volume - pi/6, d^3).

Margins.  A cell is kept for the distributions unless it reaches the floor region or
the free surface: with `criterion="cell"` (default) a cell is excluded when any of its
vertices lies below `floor_margin` (default 2 d) or above h - `surface_margin`
(default 2 d); with `criterion="centre"` when its sphere centre does.  h is the bed's
free-surface height as in `simcore.observables.free_surface_height` (mean over columns
of width ~d of the top of the highest sphere).
"""
from __future__ import annotations

from dataclasses import dataclass

import freud
import numpy as np
import xarray as xr
from scipy.optimize import curve_fit

from analysis.store.cf import attr_name, dotted_attrs, units_attrs
from analysis.store.reading import final_positions, last_tap, recorded_seed, snapshot_positions, snapshot_taps
from simcore.observables import SPHERE_VOLUME, free_surface_height


def _faces_per_cell(nlist, n_cells, n_real, min_face_area):
    q = np.asarray(nlist.query_point_indices)
    p = np.asarray(nlist.point_indices)
    w = np.asarray(nlist.weights)
    sel = (q < n_cells) & (w > min_face_area)
    q, p = q[sel], p[sel]
    to_real = p < n_real
    neighbours = np.bincount(q[to_real], minlength=n_cells)
    walls = np.bincount(q[~to_real], minlength=n_cells)
    return neighbours, walls


def periodic_cells(points, box_lengths, min_face_area=1e-6):
    """Voronoi cells of points in a box periodic in x, y and z, points in [0, L).

    Returns (number of faces, volumes) per point."""
    lengths = np.asarray(box_lengths, dtype=float)
    box = freud.box.Box(*lengths)
    pts = np.asarray(points, dtype=float) - 0.5 * lengths
    voro = freud.locality.Voronoi()
    voro.compute((box, box.wrap(pts)))
    faces, _ = _faces_per_cell(voro.nlist, len(pts), len(pts), min_face_area)
    return faces, np.asarray(voro.volumes, dtype=float)


def bed_cells(positions, lx, lz, floor_margin=2.0, surface_margin=2.0, criterion="cell", top_gap=1.0,
              min_face_area=1e-6):
    """Voronoi cells of a bed on a flat floor (mirror construction), as a Dataset over `particle`.

    Variables: neighbours, wall_faces, volume, free_volume, y, y_cell_min, y_cell_max and
    `included` (the margins); attributes: the free-surface height h, the box and the margins."""
    if criterion not in ("cell", "centre"):
        raise ValueError("criterion must be 'cell' or 'centre'")
    pos = np.array(positions, dtype=float)
    n = pos.shape[0]
    if n == 0:
        raise ValueError("no spheres")
    if np.any(pos[:, 1] < 0):
        raise ValueError("sphere centres below the floor (y < 0)")
    pos[:, 0] %= lx
    pos[:, 2] %= lz
    top = float(pos[:, 1].max() + top_gap)
    mirror = pos * np.array([1.0, -1.0, 1.0])
    pts = np.vstack([pos, mirror]) - np.array([0.5 * lx, 0.0, 0.5 * lz])
    box = freud.box.Box(lx, 2.0 * top, lz)
    voro = freud.locality.Voronoi()
    voro.compute((box, box.wrap(pts)))
    neighbours, walls = _faces_per_cell(voro.nlist, n, n, min_face_area)
    volume = np.asarray(voro.volumes, dtype=float)[:n]
    ymin = np.array([poly[:, 1].min() for poly in voro.polytopes[:n]])
    ymax = np.array([poly[:, 1].max() for poly in voro.polytopes[:n]])
    h = float(free_surface_height(np.ascontiguousarray(pos), float(lx), float(lz), 0.0))
    lo, hi = floor_margin, h - surface_margin
    if criterion == "cell":
        included = (ymin >= lo) & (ymax <= hi)
    else:
        included = (pos[:, 1] >= lo) & (pos[:, 1] <= hi)
    p = ("particle",)
    ds = xr.Dataset(
        {"neighbours": (p, neighbours, {"units": "1", "long_name": "Voronoi neighbours (faces shared with spheres)"}),
         "wall_faces": (p, walls, {"units": "1", "long_name": "cell faces on the floor or the top plane"}),
         "volume": (p, volume, {**units_attrs("d^3"), "long_name": "Voronoi cell volume"}),
         "free_volume": (p, volume - SPHERE_VOLUME, {**units_attrs("d^3"), "long_name": "free volume (cell volume - pi d^3/6)"}),
         "y": (p, pos[:, 1], {**units_attrs("d"), "long_name": "centre height above the floor"}),
         "y_cell_min": (p, ymin, {**units_attrs("d"), "long_name": "lowest vertex of the cell"}),
         "y_cell_max": (p, ymax, {**units_attrs("d"), "long_name": "highest vertex of the cell"}),
         "included": (p, included, {"units": "1", "long_name": "cell clear of the floor and free-surface margins"})},
        coords={"particle": np.arange(n)},
        attrs={"free_surface_height": h, "floor_margin": floor_margin, "surface_margin": surface_margin,
               "criterion": criterion, "top": top, attr_name("box.lx"): lx, attr_name("box.lz"): lz, "min_face_area": min_face_area,
               "method": "freud.locality.Voronoi, floor by mirror images (x, -y, z), box 2H periodic in y"})
    return ds


def snapshot_cells(realization: xr.Dataset, snapshot=None, **kw):
    """`bed_cells` of one bed of a realization dataset.

    Parameters
    ----------
    realization : xarray.Dataset
        A realization dataset (analysis.store.reading.read_dataset).
    snapshot : int, None or "last"
        A snapshot tap; None: the first snapshot, or the final positions when there are
        no snapshots; "last": the final positions, the bed after the last tap.
    **kw
        Passed to `bed_cells` (margins in d, criterion).

    Returns
    -------
    xarray.Dataset
        The cells (`bed_cells`), with the tap of the bed and the realization's seed
        (-1 when none is recorded) in its attributes.
    """
    scene = dotted_attrs(realization.attrs)
    lx, lz = float(scene["box.lx"]), float(scene["box.lz"])
    snapshots = snapshot_taps(realization)
    if isinstance(snapshot, str):
        if snapshot != "last":
            raise ValueError(f"snapshot must be a tap number, None or 'last', got {snapshot!r}")
        tap, pos = last_tap(realization), final_positions(realization)
    elif snapshots:
        tap = snapshots[0] if snapshot is None else int(snapshot)
        pos = snapshot_positions(realization, tap)
    else:
        if snapshot is not None:
            raise ValueError("the realization has no snapshots")
        tap, pos = last_tap(realization), final_positions(realization)
    ds = bed_cells(pos, lx, lz, **kw)
    ds.attrs["tap"] = tap
    ds.attrs["seed"] = recorded_seed(realization, default=-1)
    return ds


@dataclass(frozen=True)
class NormalFit:
    """Normal distribution fitted to a normalised neighbour-number histogram."""
    mean: float
    mean_err: float
    sigma: float
    sigma_err: float
    r_squared: float
    sample_mean: float        # moments of the pooled cells, with their standard errors
    sample_mean_err: float
    sample_sigma: float
    sample_sigma_err: float
    n_cells: int

    def as_dict(self):
        return dict(self.__dict__)


def _pool(cells):
    if isinstance(cells, xr.Dataset):
        cells = [cells]
    keep = [c.where(c["included"], drop=True) for c in cells]
    return (np.concatenate([c["neighbours"].values for c in keep]).astype(int),
            np.concatenate([c["free_volume"].values for c in keep]))


def _gauss(k, mu, sigma):
    return np.exp(-0.5 * ((k - mu) / sigma) ** 2) / (sigma * np.sqrt(2 * np.pi))


def fit_normal(k, p, n_cells):
    """Normal pdf (unit normalisation) fitted to P(k) with weights from the counting errors
    sqrt(max(count, 1))/n_cells; R^2 = 1 - SS_res/SS_tot (unweighted, over all bins).
    (mean, mean_err, sigma, sigma_err, R^2); NaN with fewer than three occupied bins."""
    k = np.asarray(k, dtype=float)
    p = np.asarray(p, dtype=float)
    if np.count_nonzero(p) < 3:  # two parameters need at least three occupied bins
        return np.nan, np.nan, np.nan, np.nan, np.nan
    err = np.sqrt(np.maximum(p * n_cells, 1.0)) / n_cells
    mu0 = float(np.sum(k * p))
    s0 = float(np.sqrt(max(np.sum((k - mu0) ** 2 * p), 0.25)))
    (mu, sig), cov = curve_fit(_gauss, k, p, p0=(mu0, s0), sigma=err, absolute_sigma=True,
                               bounds=([k.min() - 1, 0.05], [k.max() + 1, k.max() - k.min() + 10]))
    ss_res = float(np.sum((p - _gauss(k, mu, sig)) ** 2))
    ss_tot = float(np.sum((p - p.mean()) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else np.nan
    return mu, float(np.sqrt(cov[0, 0])), sig, float(np.sqrt(cov[1, 1])), r2


def distributions(cells, free_volume_bins=None):
    """Pooled distributions over one or several `bed_cells` datasets (included cells only).

    Returns (Dataset, NormalFit): P(neighbours) over integer `neighbours` (sums to 1) with its
    counting error, the normal fit evaluated on the same support, and the free-volume
    probability density over `free_volume` bin centres (integrates to 1).  Cells of one
    snapshot are not independent, so the counting errors are a lower bound."""
    nb, fv = _pool(cells)
    m = nb.size
    if m < 2:
        raise ValueError(f"only {m} cells clear of the margins")
    k = np.arange(nb.min(), nb.max() + 1)
    counts = np.bincount(nb - nb.min(), minlength=k.size)
    p = counts / m
    mu, mu_err, sig, sig_err, r2 = fit_normal(k, p, m)
    s = float(nb.std(ddof=1))
    fit = NormalFit(mu, mu_err, sig, sig_err, r2, float(nb.mean()), s / np.sqrt(m), s, s / np.sqrt(2 * (m - 1)), m)
    if free_volume_bins is None:
        free_volume_bins = np.histogram_bin_edges(fv, bins="fd")
    dens, edges = np.histogram(fv, bins=free_volume_bins, density=True)
    cnt, _ = np.histogram(fv, bins=edges)
    width = np.diff(edges)
    ds = xr.Dataset(
        {"p_neighbours": ("neighbours", p, {"units": "1", "long_name": "fraction of cells with this many neighbours"}),
         "p_neighbours_err": ("neighbours", np.sqrt(np.maximum(counts, 1)) / m,
                              {"units": "1", "long_name": "counting error sqrt(count)/cells"}),
         "p_neighbours_normal": ("neighbours", _gauss(k, mu, sig),
                                 {"units": "1", "long_name": "fitted normal distribution"}),
         "free_volume_density": ("free_volume", dens, {**units_attrs("d^-3"), "long_name": "probability density of the free volume"}),
         "free_volume_density_err": ("free_volume", np.sqrt(np.maximum(cnt, 1)) / (m * width),
                                     {**units_attrs("d^-3"), "long_name": "counting error"})},
        coords={"neighbours": ("neighbours", k, {"units": "1", "long_name": "Voronoi neighbours per sphere"}),
                "free_volume": ("free_volume", 0.5 * (edges[1:] + edges[:-1]),
                                {**units_attrs("d^3"), "long_name": "free volume (cell volume - pi d^3/6), bin centre"}),
                "free_volume_edge": ("free_volume_edge", edges, {**units_attrs("d^3"), "long_name": "free-volume bin edges"})},
        attrs={"n_cells": m, "normal_mean": mu, "normal_mean_err": mu_err, "normal_sigma": sig,
               "normal_sigma_err": sig_err, "normal_r_squared": r2, "sample_mean": fit.sample_mean,
               "sample_mean_err": fit.sample_mean_err, "sample_sigma": s, "sample_sigma_err": fit.sample_sigma_err,
               "mean_free_volume": float(fv.mean()), "mean_free_volume_err": float(fv.std(ddof=1) / np.sqrt(m))})
    return ds, fit
