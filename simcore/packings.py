"""Initial packings, in units of d with the floor at y = 0.

- `random_placement`: spheres dropped at random, without overlap, into a tall
  region (random sequential addition): the dilute start of a pour.  Both models
  then settle it their own way.
- `fcc_crystal`: close-packed layers with (100) planes on the floor.
- `push_apart`: the rule that makes a soft-sphere (DEM) bed, whose contacts
  overlap by about 1e-4..1e-3 d, an admissible hard-sphere start.
"""
import numpy as np
from numba import njit

from .box import wrap_lateral
from .grid import Cells, make_geometry, empty_cells, cell_of_point, cell_insert, unit_sphere_overlaps, find_pairs


def region_height(n, lx, lz, fill_fraction):
    """Height of the region that holds n spheres at solids fraction fill_fraction; centres
    lie in [1/2, height - 1/2], so one diameter is added for the half spheres at both ends
    (without it a thin bed on a small floor cannot be placed)."""
    return n * np.pi / 6.0 / (lx * lz * fill_fraction) + 1.0


def random_placement(n, lx, lz, rng, fill_fraction=0.3, y_lo=0.0, max_trials_per_sphere=200):
    """n non-overlapping unit spheres placed uniformly at random above y_lo + 1/2 (random
    sequential addition), in a region of the height that gives solids fraction
    `fill_fraction`.

    Parameters
    ----------
    n : int
    lx, lz : float
        Periods of the box, in d.
    rng : numpy Generator
    fill_fraction : float
        In (0, 0.35]: random sequential addition jams near 0.38.
    y_lo : float
        The floor, in d.
    max_trials_per_sphere : int
        Candidate centres tried per sphere before giving up.

    Returns
    -------
    (n, 3) float64 array
        Centres in d.
    """
    if not 0.0 < fill_fraction <= 0.35:
        raise ValueError(f"fill_fraction must be in (0, 0.35] for random placement, got {fill_fraction}")
    height = max(region_height(n, lx, lz, fill_fraction), 1.0)
    pos = np.zeros((n, 3))
    geom = make_geometry(lx, lz, y_lo, y_lo + height, 1.0)
    cells = Cells(*empty_cells(geom, 16, n))
    placed = 0
    budget = max_trials_per_sphere * n
    while placed < n and budget > 0:
        batch = min(budget, 4 * (n - placed) + 64)
        trials = rng.random((batch, 3))
        budget -= batch
        placed += _place(pos, placed, trials, geom, cells, y_lo, height)
    if placed < n:
        raise RuntimeError(f"random placement placed only {placed} of {n} spheres; lower fill_fraction")
    return pos


@njit(cache=True)
def _place(pos, placed, trials, geom, cells, y_lo, height):
    """Try the candidate centres `trials` (uniform in [0,1)^3) in order; keep those that fit."""
    count, members, slot, cell_of = cells
    lx = geom.lx
    lz = geom.lz
    n = pos.shape[0]
    added = 0
    for t in range(trials.shape[0]):
        if placed + added == n:
            break
        x = trials[t, 0] * lx
        y = y_lo + 0.5 + trials[t, 1] * (height - 1.0)
        z = trials[t, 2] * lz
        if unit_sphere_overlaps(-1, x, y, z, pos, geom, count, members):
            continue
        k = placed + added
        pos[k, 0] = x
        pos[k, 1] = y
        pos[k, 2] = z
        cell_insert(k, cell_of_point(x, y, z, geom), count, members, slot, cell_of)
        added += 1
    return added


def fcc_crystal(nx, nz, layers):
    """Close-packed crystal of `layers` square layers of nx * nz spheres, (100) planes
    parallel to the floor, resting on it: layer spacing 1/sqrt(2), ABAB offset (1/2, 1/2).
    Fills a periodic box of nx * nz exactly; interior solids fraction pi/(3 sqrt 2)."""
    ix, iz = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")
    base = np.column_stack([ix.ravel() + 0.25, iz.ravel() + 0.25])
    out = []
    for k in range(layers):
        shift = 0.5 * (k % 2)
        y = np.full(base.shape[0], 0.5 + k / np.sqrt(2.0))
        out.append(np.column_stack([base[:, 0] + shift, y, base[:, 1] + shift]))
    return np.ascontiguousarray(np.vstack(out))


def push_apart(pos, lx, lz, clearance=1e-9, max_passes=10_000):
    """A copy of the bed `pos` (units of d) with no two centres closer than 1 and no centre
    below 1/2, moved as little as a simple deterministic rule allows.

    Each pass lifts every sphere that dips into the floor to y = 1/2 + clearance, then
    finds every pair closer than 1 and moves both spheres apart along their line of
    centres, each by half the gap to 1 + clearance (all pairs of a pass at once, Jacobi
    style, so the result does not depend on the order of the spheres).  A pass can
    create new, smaller overlaps with third spheres; passes repeat until none is left.
    Returns (positions, passes, largest overlap found in the input, in d).  A bed
    that is still overlapping after max_passes raises ValueError."""
    pos = np.array(pos, dtype=np.float64, copy=True)
    wrap_lateral(pos, lx, lz)
    largest = max(0.0, float(0.5 - pos[:, 1].min())) if len(pos) else 0.0
    target = 1.0 + clearance
    for passes in range(max_passes + 1):
        low = pos[:, 1] < 0.5
        pos[low, 1] = 0.5 + clearance
        i, j = find_pairs(pos, lx, lz, 1.0)
        if len(i):
            sep = pos[j] - pos[i]
            sep[:, 0] -= lx * np.rint(sep[:, 0] / lx)
            sep[:, 2] -= lz * np.rint(sep[:, 2] / lz)
            dist = np.sqrt((sep * sep).sum(axis=1))
            close = dist < 1.0
            i, j, sep, dist = i[close], j[close], sep[close], dist[close]
        if not len(i):
            if not low.any():
                return pos, passes, largest
            continue
        if passes == 0:
            largest = max(largest, float(1.0 - dist.min()))
        if np.any(dist == 0.0):
            raise ValueError("two spheres share a centre: no direction to push them apart")
        shift = (0.5 * (target - dist) / dist)[:, None] * sep
        move = np.zeros_like(pos)
        np.add.at(move, j, shift)
        np.add.at(move, i, -shift)
        pos += move
        wrap_lateral(pos, lx, lz)
    raise ValueError(f"spheres still overlap after {max_passes} push-apart passes")
