"""Observables of a bed, in units of the sphere diameter d (docs/MODELS.md, observables).

Positions are passed in units of d with the floor at y_floor (0 at rest), so
MC (which works in d) and DEM (which works in metres) share one implementation.

The definitions (also in docs/MODELS.md):
- free-surface height h: the lateral box is cut into round(L/d) columns per
  direction (width ~d); h is the mean, over the columns that hold at least one
  centre, of the top (y + 1/2) of the highest sphere whose centre lies in the
  column, measured from the floor.
- bulk solids fraction: exact sphere-slab intersection volumes over the
  region [y_lo, h - margin] above the floor.
- contacts: spheres i, j touch when |x_i - x_j| <= c d (c = 1.05 by default);
  a sphere touches the floor when its centre is within c d / 2 of it, i.e. the
  same rule for a sphere inflated by the factor c.  Mean coordination is the
  mean number of sphere-sphere contacts of the spheres whose centres lie in the
  bulk region; floor contacts are counted separately.
"""
from dataclasses import dataclass

import numpy as np
from numba import njit

from .grid import find_pairs

SPHERE_VOLUME = np.pi / 6.0  # in d^3
MAX_CONTACTS = 16  # bins of the coordination-number distribution: 0 .. MAX_CONTACTS-1
MIN_REGION = 1.0   # a bulk region thinner than one diameter gives no bulk nu (NaN)


@njit(cache=True)
def _cap_primitive(t):
    # integral of pi (r^2 - s^2) ds from 0 to t, r = 1/2
    return np.pi * (0.25 * t - t * t * t / 3.0)


@njit(cache=True)
def sphere_slab_volume(yc, a, b):
    """Exact volume of the unit-diameter sphere centred at height yc inside a <= y <= b."""
    lo = max(a - yc, -0.5)
    hi = min(b - yc, 0.5)
    if hi <= lo:
        return 0.0
    return _cap_primitive(hi) - _cap_primitive(lo)


@njit(cache=True)
def slab_solid_volume(y, a, b):
    total = 0.0
    for i in range(y.shape[0]):
        total += sphere_slab_volume(y[i], a, b)
    return total


@njit(cache=True)
def free_surface_height(pos, lx, lz, y_floor):
    """Mean over occupied columns (width ~d) of the top of the highest sphere, above the floor."""
    ncx = max(1, int(np.rint(lx)))
    ncz = max(1, int(np.rint(lz)))
    top = np.full(ncx * ncz, -np.inf)
    for i in range(pos.shape[0]):
        cx = min(int(pos[i, 0] / lx * ncx), ncx - 1)
        cz = min(int(pos[i, 2] / lz * ncz), ncz - 1)
        k = cz * ncx + cx
        if pos[i, 1] > top[k]:
            top[k] = pos[i, 1]
    total = 0.0
    occupied = 0
    for k in range(top.shape[0]):
        if top[k] > -np.inf:
            total += top[k] + 0.5 - y_floor
            occupied += 1
    if occupied == 0:
        return 0.0
    return total / occupied


@njit(cache=True)
def _profiles(y, area, edges):
    nb = edges.shape[0] - 1
    width = edges[1] - edges[0]
    nu = np.zeros(nb)
    nbar = np.zeros(nb)
    n = y.shape[0]
    for i in range(n):
        yc = y[i]
        k = int(np.floor((yc - edges[0]) / width))
        if 0 <= k < nb:
            nbar[k] += 1.0
        k_lo = max(0, int(np.floor((yc - 0.5 - edges[0]) / width)))
        k_hi = min(nb - 1, int(np.floor((yc + 0.5 - edges[0]) / width)))
        for kk in range(k_lo, k_hi + 1):
            nu[kk] += sphere_slab_volume(yc, edges[kk], edges[kk + 1])
    for k in range(nb):
        nu[k] /= area * width
        nbar[k] /= max(n, 1)
    return nu, nbar


@dataclass(frozen=True)
class ObservationParams:
    """How a bed is measured; lengths in units of d."""
    lx: float
    lz: float
    margin: float = 2.0           # bulk region stops this far below the free surface
    y_lo: float = 0.0             # bulk region starts this far above the floor
    bin_width: float = 0.05       # profile bins
    profile_top: float = 40.0     # profiles cover [0, profile_top] above the floor
    contact_cutoff: float = 1.05  # in units of d

    @property
    def bin_edges(self):
        nb = int(np.ceil(self.profile_top / self.bin_width - 1e-9))
        return np.arange(nb + 1) * self.bin_width

    @property
    def bin_centres(self):
        e = self.bin_edges
        return 0.5 * (e[1:] + e[:-1])


def observe(pos, p: ObservationParams, y_floor=0.0):
    """All per-tap observables for positions in units of d."""
    n = pos.shape[0]
    y = np.ascontiguousarray(pos[:, 1]) - y_floor
    area = p.lx * p.lz
    h = free_surface_height(pos, p.lx, p.lz, y_floor)
    y_hi = h - p.margin
    if y_hi - p.y_lo >= MIN_REGION:
        nu = slab_solid_volume(y, p.y_lo, y_hi) / (area * (y_hi - p.y_lo))
    else:
        nu = np.nan  # bed too thin for the region (under 1 d): reported as missing, not as a number
    nu_global = n * SPHERE_VOLUME / (area * h) if h > 0 else np.nan
    nu_prof, nbar = _profiles(y, area, p.bin_edges)
    zc, zfloor, dist = coordination(pos, p, y_floor, p.y_lo, y_hi)
    return {
        "nu": nu,
        "nu_global": nu_global,
        "height": h,
        "potential_energy": float(y.mean()) if n else np.nan,
        "coordination": zc,
        "floor_contacts": zfloor,
        "coordination_distribution": dist,
        "nu_profile": nu_prof,
        "n_bar": nbar,
        "n_bar_outside": 1.0 - nbar.sum() if n else 0.0,
    }


def coordination(pos, p: ObservationParams, y_floor, y_lo, y_hi):
    """(mean contacts of bulk spheres, number of floor contacts, distribution of N_c in the bulk)."""
    n = pos.shape[0]
    contacts = np.zeros(n, dtype=np.int64)
    if n >= 2:
        i, j = find_pairs(pos, p.lx, p.lz, p.contact_cutoff)
        np.add.at(contacts, i, 1)
        np.add.at(contacts, j, 1)
    y = pos[:, 1] - y_floor
    floor = int(np.count_nonzero(y <= 0.5 * p.contact_cutoff))
    bulk = (y >= y_lo) & (y <= y_hi)
    dist = np.bincount(np.minimum(contacts[bulk], MAX_CONTACTS - 1), minlength=MAX_CONTACTS)
    dist = dist / max(int(bulk.sum()), 1)
    zc = float(contacts[bulk].mean()) if bulk.any() else np.nan
    return zc, floor, dist
