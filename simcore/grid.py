"""The cell grid: O(N) neighbour search over the periodic box with a floor.

The grid has cells of at least `min_cell` in every direction, so every sphere
within `min_cell` of a point lies in the 27 cells around it.  Laterally it
tiles the periodic box exactly; vertically it spans [y0, y0 + ny*hy) and the
bottom and top layers also take everything below and above them.  That keeps
the search correct at any height (the top is open: a sphere may fly far above
the bed) at the price of a slower search only for spheres outside the span.

Storage is fixed-capacity per cell (`members[cell, slot]`), so the MC kernel
can move one sphere between cells in O(1) without rebuilding.  A cell that
overflows is reported, never silently truncated.

A grid is its geometry (`CellGeometry`) and its bookkeeping (`Cells`).
"""
from typing import NamedTuple

import numpy as np
from numba import njit


class CellGeometry(NamedTuple):
    """The cells of a grid: nx nz columns of ny cells of hx x hy x hz, in the length unit of
    the positions, from height y0, over a box of periods lx and lz."""
    nx: int
    ny: int
    nz: int
    hx: float
    hy: float
    hz: float
    y0: float
    lx: float
    lz: float


class Candidates(NamedTuple):
    """Every sphere's neighbours within a cutoff as one flat list, sphere by sphere."""
    count: np.ndarray      # int64 (N): neighbours of sphere i
    offsets: np.ndarray    # int64 (N + 1): where the run of sphere i starts
    j: np.ndarray          # int32: the partner
    sx: np.ndarray         # float64: the partner's lateral image shift in x (0 or +-lx)
    sz: np.ndarray         # float64: the same in z
    d2: np.ndarray         # float64: the squared centre distance


class Cells(NamedTuple):
    """The members of each cell: count[c] of them in members[c, :count[c]] (int32); sphere i
    is members[cell_of[i], slot[i]]."""
    count: np.ndarray
    members: np.ndarray
    slot: np.ndarray
    cell_of: np.ndarray


def make_geometry(lx, lz, y_lo, y_hi, min_cell):
    """The cell geometry over [y_lo, y_hi] of the periodic box lx x lz.

    Parameters
    ----------
    lx, lz : float
        Periods of the box.
    y_lo, y_hi : float
        The heights the grid spans (outside it the bottom and top layers take everything).
    min_cell : float
        The smallest side a cell may have, in the unit of the other lengths.

    Returns
    -------
    CellGeometry
    """
    if not (min_cell > 0):
        raise ValueError(f"cell size must be positive, got {min_cell}")
    nx = max(1, int(lx // min_cell))
    nz = max(1, int(lz // min_cell))
    span = max(y_hi - y_lo, min_cell)
    ny = max(1, int(span // min_cell))
    return CellGeometry(nx, ny, nz, lx / nx, span / ny, lz / nz, float(y_lo), float(lx), float(lz))


@njit(cache=True)
def n_cells(geom):
    """The number of cells of the geometry `geom` (a CellGeometry)."""
    return geom.nx * geom.ny * geom.nz


@njit(cache=True)
def cell_coords(x, y, z, geom):
    """Integer cell coordinates of a point.

    Parameters
    ----------
    x, y, z : float
        The point, x in [0, lx) and z in [0, lz) (laterally wrapped); y at any height.
    geom : CellGeometry

    Returns
    -------
    (ix, iy, iz) : int
        iy clamped to the grid's layers (the bottom and top layers take everything beyond).
    """
    nx = geom.nx
    ny = geom.ny
    nz = geom.nz
    ix = min(int(x / geom.hx), nx - 1)
    iz = min(int(z / geom.hz), nz - 1)
    t = (y - geom.y0) / geom.hy
    if t < 0.0:
        iy = 0
    elif t >= ny:
        iy = ny - 1
    else:
        iy = int(t)
    return ix, iy, iz


@njit(cache=True)
def cell_of_point(x, y, z, geom):
    """The index of the cell that holds the point (x, y, z), laterally wrapped (see cell_coords)."""
    ix, iy, iz = cell_coords(x, y, z, geom)
    return (iy * geom.nz + iz) * geom.nx + ix


@njit(cache=True)
def cell_insert(i, c, count, members, slot, cell_of):
    """Put particle i into cell c.

    Parameters
    ----------
    i, c : int
        The particle and the cell.
    count, members, slot, cell_of : int32 arrays
        The grid's bookkeeping (Cells), updated in place.

    Returns
    -------
    bool
        False if the cell is full (then nothing changed).
    """
    k = count[c]
    if k >= members.shape[1]:
        return False
    members[c, k] = i
    slot[i] = k
    cell_of[i] = c
    count[c] = k + 1
    return True


@njit(cache=True)
def cell_remove(i, count, members, slot, cell_of):
    """Take particle i out of its cell (the cell's last member fills its slot); the
    arrays are those of cell_insert, updated in place."""
    c = cell_of[i]
    k = slot[i]
    last = count[c] - 1
    j = members[c, last]
    members[c, k] = j
    slot[j] = k
    count[c] = last
    cell_of[i] = -1


@njit(cache=True)
def empty_cells(geom, capacity, n):
    """An empty grid.

    Parameters
    ----------
    geom : CellGeometry
    capacity : int
        Members a cell has room for.
    n : int
        Particles the bookkeeping has room for.

    Returns
    -------
    (count, members, slot, cell_of) : int32 arrays
        The fields of Cells.
    """
    nc = n_cells(geom)
    count = np.zeros(nc, dtype=np.int32)
    members = np.full((nc, capacity), -1, dtype=np.int32)
    slot = np.full(n, -1, dtype=np.int32)
    cell_of = np.full(n, -1, dtype=np.int32)
    return count, members, slot, cell_of


@njit(cache=True)
def build_cells(pos, geom, capacity):
    """Fill a fresh grid with the particles `pos` ((N, 3) float64, laterally wrapped).

    Returns
    -------
    (count, members, slot, cell_of, overflow_cell)
        The fields of Cells, and -1 on success, else the first cell that ran out of its
        `capacity` slots.
    """
    n = pos.shape[0]
    count, members, slot, cell_of = empty_cells(geom, capacity, n)
    for i in range(n):
        c = cell_of_point(pos[i, 0], pos[i, 1], pos[i, 2], geom)
        if not cell_insert(i, c, count, members, slot, cell_of):
            return count, members, slot, cell_of, c
    return count, members, slot, cell_of, -1


def cells_for(pos, geom, capacity):
    """The grid's bookkeeping of the spheres `pos` (build_cells that raises on overflow).

    Parameters
    ----------
    pos : (N, 3) float64 array
        Centres, laterally wrapped.
    geom : CellGeometry
    capacity : int
        Members a cell has room for.

    Returns
    -------
    Cells
    """
    count, members, slot, cell_of, bad = build_cells(pos, geom, capacity)
    if bad >= 0:
        raise RuntimeError(
            f"cell {bad} holds more than {capacity} sphere centres: the packing is denser "
            "than spheres of this diameter allow (overlapping input?)")
    return Cells(count, members, slot, cell_of)


def cell_order(pos, lx, lz):
    """The permutation that numbers spheres cell by cell (unit cells: layer, then row,
    then column), so that spheres close in space are close in memory.

    Parameters
    ----------
    pos : (N, 3) float array
        Centres in units of d.
    lx, lz : float
        Periods of the box, in d.

    Returns
    -------
    (N,) int array
        pos[order] is numbered cell by cell.

    The DEM force loop reads the partners of each sphere from memory; with a
    random numbering those reads scatter over all the particle arrays.  Numbering a
    bed this way before its pour keeps them near for the whole pour, because spheres
    fall nearly straight down and keep their order.
    """
    x = np.floor(np.mod(pos[:, 0], lx))
    z = np.floor(np.mod(pos[:, 2], lz))
    return np.lexsort((x, z, np.floor(pos[:, 1])))


@njit(cache=True, inline="always")
def wrap_cell(j, n, length):
    """A neighbour cell index j (at most one beyond either edge) wrapped into [0, n), and the
    shift that moves a member of the wrapped cell to its image beside the original cell."""
    if j < 0:
        return j + n, -length
    if j >= n:
        return j - n, length
    return j, 0.0


@njit(cache=True)
def unit_sphere_overlaps(i, x, y, z, pos, geom, count, members):
    """Whether a unit-diameter sphere at (x, y, z) overlaps a sphere of the grid.

    Parameters
    ----------
    i : int
        A sphere not to test against (itself), or -1 to test against all.
    x, y, z : float
        The centre, in d, laterally wrapped.
    pos : (N, 3) float64 array
        The grid's spheres, in d.
    geom : CellGeometry
    count, members : int32 arrays
        The grid's Cells fields.

    Returns
    -------
    bool
        True if some centre is closer than 1 d.  Periodic images are reached by shifting
        the neighbour cells, so this is exact for any box >= 1 d.
    """
    nx = geom.nx
    ny = geom.ny
    nz = geom.nz
    lx = geom.lx
    lz = geom.lz
    ix, iy, iz = cell_coords(x, y, z, geom)
    for oy in range(-1, 2):
        jy = iy + oy
        if jy < 0 or jy >= ny:
            continue
        for oz in range(-1, 2):
            jz, sz = wrap_cell(iz + oz, nz, lz)
            for ox in range(-1, 2):
                jx, sx = wrap_cell(ix + ox, nx, lx)
                c = (jy * nz + jz) * nx + jx
                for k in range(count[c]):
                    j = members[c, k]
                    if j == i:
                        continue
                    dx = pos[j, 0] + sx - x
                    dy = pos[j, 1] - y
                    dz = pos[j, 2] + sz - z
                    if dx * dx + dy * dy + dz * dz < 1.0:
                        return True
    return False


def find_pairs(pos, lx, lz, rc, capacity=32):
    """All pairs i < j with centre distance <= rc (periodic in x and z), in O(N).

    Parameters
    ----------
    pos : (N, 3) float64 array
        Centres, laterally wrapped, in any length unit.
    lx, lz : float
        Periods of the box, same unit.
    rc : float
        The cutoff, same unit.
    capacity : int
        Members a cell of side >= rc has room for.

    Returns
    -------
    (i, j) : int32 arrays
        The pairs, i < j.
    """
    n = pos.shape[0]
    empty = np.empty(0, dtype=np.int32)
    if n < 2:
        return empty, empty
    geom = make_geometry(lx, lz, float(pos[:, 1].min()), float(pos[:, 1].max()) + rc, rc)
    near = neighbours_within(pos, geom, cells_for(pos, geom, capacity), rc, True)
    return np.repeat(np.arange(n, dtype=np.int32), near.count), near.j


@njit(cache=True)
def _neighbour_candidates(pos, geom, cells, rc, half, out, fill):
    """Count (fill = False, into out.count) or list (fill = True, into `out` from
    out.offsets) every periodic neighbour within rc of each sphere: both ways round, or
    with `half` only those of higher index (each pair once, i < j).  The one walk over
    the 27 cells around a sphere, for the neighbour rows and for find_pairs."""
    count, members, cell_of = cells.count, cells.members, cells.cell_of
    nb_count, offsets, out_j, out_sx, out_sz, out_d2 = out
    nx = geom.nx
    ny = geom.ny
    nz = geom.nz
    lx = geom.lx
    lz = geom.lz
    rc2 = rc * rc
    for i in range(pos.shape[0]):
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        c = cell_of[i]
        ix = c % nx
        iz = (c // nx) % nz
        iy = c // (nx * nz)
        k = 0
        for oy in range(-1, 2):
            jy = iy + oy
            if jy < 0 or jy >= ny:
                continue
            for oz in range(-1, 2):
                jz, sz = wrap_cell(iz + oz, nz, lz)
                for ox in range(-1, 2):
                    jx, sx = wrap_cell(ix + ox, nx, lx)
                    cc = (jy * nz + jz) * nx + jx
                    for m in range(count[cc]):
                        j = members[cc, m]
                        if j == i or (half and j < i):
                            continue
                        dx = pos[j, 0] + sx - xi
                        dy = pos[j, 1] - yi
                        dz = pos[j, 2] + sz - zi
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 <= rc2:
                            if fill:
                                e = offsets[i] + k
                                out_j[e] = j
                                out_sx[e] = sx
                                out_sz[e] = sz
                                out_d2[e] = d2
                            k += 1
        nb_count[i] = k


def neighbours_within(pos, geom, cells, rc, half):
    """Every sphere's neighbours within rc as one flat list (see _neighbour_candidates).

    Parameters
    ----------
    pos : (N, 3) float64 array
        Centres, laterally wrapped.
    geom : CellGeometry
        With cells of side >= rc.
    cells : Cells
        The grid of `pos`.
    rc : float
        The cutoff, in the unit of `pos`.
    half : bool
        Each pair once (j > i) instead of both ways round.

    Returns
    -------
    Candidates
    """
    n = pos.shape[0]
    nb_count = np.zeros(n, dtype=np.int64)
    offsets = np.zeros(n + 1, dtype=np.int64)
    dummy_i = np.empty(0, dtype=np.int32)
    dummy_f = np.empty(0)
    _neighbour_candidates(pos, geom, cells, rc, half, Candidates(nb_count, offsets, dummy_i, dummy_f, dummy_f, dummy_f),
                          False)
    np.cumsum(nb_count, out=offsets[1:])
    total = offsets[n]
    out = Candidates(nb_count, offsets, np.empty(total, dtype=np.int32), np.empty(total), np.empty(total),
                     np.empty(total))
    _neighbour_candidates(pos, geom, cells, rc, half, out, True)
    return out
