"""Neighbour rows: a Verlet list for moves of one sphere at a time (MC).

The rows are one array of 16-byte entries, row i from start[i].  Its first
ROW_HEAD entries are 64 bytes of float64, read through `hd` from 2 start[i]: the
sphere's position (x, y, z), then its reference position (where it was when its
row was last made), then two spare.  Then come its `deg[i]` listed neighbours,
up to a capacity start[i+1] - start[i].  A neighbour entry e holds the
partner's periodic image in the frame of sphere i, image = position +
(shx, 0, shz) with shifts 0 or +-L, as three int32 in fixed point
(`ent[e, :3]` = rint(image 2^k), `to_fixed`), and one int32 (`ent[e, META]`,
packed by `ent_meta`): the entry of the same pair seen from the other end
(`rev`) and the codes of the two shifts.  `nbr[e]` (its own array, read only off
the hot path) names the partner.  The scale 2^k is fixed for the life of the
rows (`Rows.scale`).

A trial move of i reads its row and nothing else.  The rows hold copies: when a
sphere moves, its image in each neighbour's row is rewritten through `rev`,
which the moving sphere's own row (just read by the trial) holds.  Why 32-bit
copies and the packing: a trial reads, and an accepted move writes, half the
bytes of float64 copies with separate shift and back-reference arrays, and the
rows of 55 296 spheres built at delta = 0.1 take 22 MB (and 5.5 MB of `nbr`)
instead of 61 MB (docs/decisions/).

Exactness of the fixed-point copies.  A copy c of the float64 image v (what the
float64 rows held, v = position + shift) is within 1/2 of v 2^k in every
coordinate (2^k is a power of two, so v 2^k is exact and rint rounds it once),
and so is the trial point t.  The squared distance of the integers c - t is
exact in int64, and it is within 2 sqrt(3) |v - x| 2^k + 3 of that of the float64
points times 4^k: so one more than `fixed_point_band(2^k)` 4^k from 4^k decides
the overlap as the float64 rows would; one inside the band is recomputed from
the partner's float64 position and the shift, the arithmetic of the float64
rows.  Every decision is that of float64 copies.  Why fixed point and not
float32: the error of a float32 copy grows with the size of the coordinate (up
to 2 L), and so did the band, to 4.6e-5 on the 55 296-sphere bed, where the trials
inside it read the partner's float64 position from memory; the fixed-point
band is 4 / 2^k + 1e-12: 4.8e-7 there (2^k = 2^23), 1.2e-7 on the 6 d and 12 d boxes.
`fixed_point_scale` picks the largest 2^k that keeps coordinates up to twice
their present bound below 2^30; a trial above that (a sphere climbing at finite
beta) stops the kernel for rows built afresh with a smaller scale.

Exactness of the list.  Invariant: a pair that is not listed has references
more than 1 + skin apart, and every sphere and every trial position stays
within skin/2 of its own reference.  Then an unlisted pair is more than 1
apart.  A trial that would leave its sphere's skin ball first re-references
that one sphere (`rereference`): its pairs leave their partners' rows, its
reference becomes its position, and every sphere whose reference lies within
1 + skin of it (a cell grid of the references finds them) is listed at both
ends.  So the rows follow the bed sphere by sphere, at the cost of one local
search per sphere that has drifted skin/2, never a rebuild of the whole list;
a full build happens only when a row runs out of room or the caller wants a
smaller skin.  The rows need the box to be at least 3 (1 + skin) wide, so that
a sphere sees at most one image of any other within reach
(`neighbour_rows_fit`); then every shift is -L, 0 or +L.

Rows are nearest first when built (a trial move that overlaps usually
overlaps a touching neighbour); pairs added later go to the end.
"""
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .box import image_shift, shift_code, code_shift
from .grid import (CellGeometry, Cells, build_cells, cell_insert, cell_of_point, cell_remove, wrap_cell,
                   neighbours_within)

ROW_HEAD = 4      # 16-byte entries before the neighbours: position and reference, float64
ROW_SLACK = 6     # free entries per row for pairs made by re-referencing
REF_CELL_CAPACITY = 64
REV_SHIFT = 4     # meta = rev << 4 | (x shift code) << 2 | (z shift code), codes 0, 1, 2 for -L, 0, +L
MAX_ENTRIES = 1 << 27
META = 3          # the int32 of an entry that holds its meta word (after the image's x, y, z)
FIXED_LIMIT = float(1 << 30)   # |coordinate| 2^k below this: differences of two fit an int32, squares an int64
MIN_SCALE_BITS = 10  # 2^k >= 2^10, for which fixed_point_band holds: coordinates up to 2^20 d


class Rows(NamedTuple):
    """Neighbour rows (see the module's docstring) and the cell grid of their references."""
    start: np.ndarray      # int32 (N + 1): the first entry of row i; its capacity ends at start[i + 1]
    deg: np.ndarray        # int32 (N): neighbours listed in row i
    hd: np.ndarray         # float64 view of the entries: position and reference of i from 2 start[i]
    ent: np.ndarray        # int32 (entries, 4) view of the same memory: image (fixed point) and meta
    nbr: np.ndarray        # int32 (entries): the partner an entry names
    scale: float           # the fixed-point scale 2^k of the images
    grid: CellGeometry     # the cell grid of the references
    cells: Cells


def neighbour_rows_fit(lx, lz, skin):
    """Whether a box of periods lx x lz (in d) is wide enough for rows of this skin (d):
    at least 3 (1 + skin) each way, so that a sphere sees at most one image of any other."""
    return lx >= 3.0 * (1.0 + skin) and lz >= 3.0 * (1.0 + skin)


def fixed_point_scale(lx, lz, y_hi):
    """The rows' scale 2^k: the largest power of two with every coordinate of a copy or a
    trial (x, z in [-L, 2L), y up to twice max(y_hi, 1/2) + 1) below FIXED_LIMIT / 2^k.

    Parameters
    ----------
    lx, lz : float
        Periods of the box, in d.
    y_hi : float
        The highest centre, in d.

    Returns
    -------
    float
        2^k: 2^25 (a resolution of 3e-8 d) for the reference box, 2^23 for L = 48 d.

    Raises
    ------
    ValueError
        For a bound that is not finite or needs 2^k < 2^MIN_SCALE_BITS.
    """
    if not (math.isfinite(lx) and math.isfinite(lz) and math.isfinite(y_hi)):
        raise ValueError(f"neighbour rows: box and heights must be finite, got L = {lx}, {lz}, top {y_hi}")
    bound = max(2.0 * lx, 2.0 * lz, 2.0 * max(y_hi, 0.5) + 1.0)
    _, e = math.frexp(FIXED_LIMIT / bound)     # FIXED_LIMIT / bound = f 2^e, 1/2 <= f < 1
    if e - 1 < MIN_SCALE_BITS:
        raise ValueError(f"neighbour rows: coordinates up to {bound:g} d are beyond their fixed-point range "
                         f"({FIXED_LIMIT / 2.0 ** MIN_SCALE_BITS:g} d)")
    return math.ldexp(1.0, e - 1)


@njit(cache=True, inline="always")
def to_fixed(v, scale):
    """The fixed-point copy of a coordinate v (d): int32 rint(v scale), exact to 1/2 (scale a
    power of 2)."""
    return np.int32(np.rint(v * scale))


@njit(cache=True, inline="always")
def fixed_point_band(scale):
    """Half-width of the band around 1 in which a squared distance of fixed-point copies at
    scale 2^k = `scale` does not decide an overlap (see above), in units of d^2.  Copy and
    trial point are each within 1/2 of the scaled float64 values per coordinate, so the
    integer difference is within 1 of the scaled one, and the exact integer square sum is
    within 2 sqrt(3) |v - x| 2^k + 3 of the scaled one, |v - x| <= 1 + band near contact:
    4 / 2^k covers it with 0.5 / 2^k to spare for 2^k >= 2^MIN_SCALE_BITS; 1e-12 covers
    the float64 rounding of the reference value and of the bounds (1 -+ band) 4^k."""
    return 4.0 / scale + 1e-12


@njit(cache=True, inline="always")
def ent_meta(rev, sx, sz):
    """The meta word of an entry: back reference `rev` (the entry of the same pair in the
    partner's row) and the codes of the image shifts sx, sz (-L, 0 or +L)."""
    return (rev << REV_SHIFT) | (shift_code(sx) << 2) | shift_code(sz)


@njit(cache=True, inline="always")
def reverse_meta(m, k):
    """The meta of the other end of the pair whose entry k holds meta m: rev = k and both
    shift codes negated (2 - code), in integer arithmetic: ent_meta(k, -sx, -sz) costs two
    float branches per partner in every accepted MC move."""
    return (k << REV_SHIFT) | (0b1010 - (m & 0b1111))


@njit(cache=True, inline="always")
def meta_rev(m):
    """The back reference of the meta word m."""
    return m >> REV_SHIFT


@njit(cache=True, inline="always")
def meta_shift_x(m, lx):
    """The x shift (-lx, 0 or +lx) of the meta word m."""
    return code_shift((m >> 2) & 3, lx)


@njit(cache=True, inline="always")
def meta_shift_z(m, lz):
    """The z shift (-lz, 0 or +lz) of the meta word m."""
    return code_shift(m & 3, lz)


def _row_storage(e_total):
    """hd (float64, 2 per entry) and ent (int32, e_total x 4): views of one numpy
    allocation of 16-byte entries starting on a cache line; and nbr (int32).  Why one
    numpy allocation: a trial reads a random row and an accepted move writes ~13 more, so
    on large beds nearly every access missed the TLB with 4 KiB pages.  numpy's allocator
    asks the kernel for transparent huge pages for blocks of 4 MiB and more (madvise),
    which the rows reach from about 10 000 spheres on (16 B per entry, ~25 entries per
    sphere); numba's allocator does not (docs/decisions/)."""
    if e_total >= MAX_ENTRIES:
        raise ValueError(f"neighbour rows: {e_total} entries are more than the {MAX_ENTRIES} a back reference can name")
    buf = np.empty(16 * e_total + 64, dtype=np.uint8)
    off = (-buf.ctypes.data) % 64
    raw = buf[off:off + 16 * e_total]
    hd = raw.view(np.float64)
    ent = raw.view(np.int32).reshape(e_total, 4)
    nbr = np.empty(e_total, dtype=np.int32)
    return hd, ent, nbr


@njit(cache=True)
def _row_starts(nb_count, slack, start):
    start[0] = 0
    for i in range(nb_count.shape[0]):
        start[i + 1] = start[i] + ROW_HEAD + nb_count[i] + slack


@njit(cache=True, inline="always")
def _set_entry(e, j, x, y, z, meta_e, ent, nbr, scale):
    """Entry e: partner j at image (x, y, z) (float64, stored in fixed point at `scale`)."""
    ent[e, 0] = to_fixed(x, scale)
    ent[e, 1] = to_fixed(y, scale)
    ent[e, 2] = to_fixed(z, scale)
    ent[e, META] = meta_e
    nbr[e] = j


@njit(cache=True)
def _assemble_rows(pos, cand, start, deg, hd, ent, nbr, scale):
    """Fill the rows from the Candidates `cand` (each run sorted in place, nearest first)."""
    nb_count, offsets, cand_j, cand_sx, cand_sz, cand_d2 = cand
    n = pos.shape[0]
    ent[:] = 0
    nbr[:] = -1
    for i in range(n):
        b = start[i]
        h = 2 * b
        for a in range(3):
            hd[h + a] = pos[i, a]
            hd[h + 3 + a] = pos[i, a]
        o = offsets[i]
        m = nb_count[i]
        deg[i] = m
        for q in range(1, m):          # insertion sort of the short candidate run by distance
            d2 = cand_d2[o + q]
            j = cand_j[o + q]
            sx = cand_sx[o + q]
            sz = cand_sz[o + q]
            p = q - 1
            while p >= 0 and cand_d2[o + p] > d2:
                cand_d2[o + p + 1] = cand_d2[o + p]
                cand_j[o + p + 1] = cand_j[o + p]
                cand_sx[o + p + 1] = cand_sx[o + p]
                cand_sz[o + p + 1] = cand_sz[o + p]
                p -= 1
            cand_d2[o + p + 1] = d2
            cand_j[o + p + 1] = j
            cand_sx[o + p + 1] = sx
            cand_sz[o + p + 1] = sz
        for q in range(m):
            src = o + q
            j = cand_j[src]
            sx = cand_sx[src]
            sz = cand_sz[src]
            _set_entry(b + ROW_HEAD + q, j, pos[j, 0] + sx, pos[j, 1], pos[j, 2] + sz, ent_meta(0, sx, sz),
                       ent, nbr, scale)
    for i in range(n):
        for e in range(start[i] + ROW_HEAD, start[i] + ROW_HEAD + deg[i]):
            j = nbr[e]
            for f in range(start[j] + ROW_HEAD, start[j] + ROW_HEAD + deg[j]):
                if nbr[f] == i:
                    ent[e, META] |= f << REV_SHIFT
                    break


def build_neighbour_rows(pos, lx, lz, skin):
    """Neighbour rows of unit spheres, list radius 1 + skin.

    Parameters
    ----------
    pos : (N, 3) float64 array
        Centres in d, laterally wrapped.
    lx, lz : float
        Periods of the box in d; they must satisfy neighbour_rows_fit.
    skin : float
        The list radius less one sphere diameter, in d.

    Returns
    -------
    Rows
    """
    n = pos.shape[0]
    rc = 1.0 + skin
    y_lo = float(pos[:, 1].min())
    y_hi = float(pos[:, 1].max())
    nx = max(1, int(lx // rc))
    nz = max(1, int(lz // rc))
    span = max(y_hi + rc - y_lo, rc)
    ny = max(1, int(span // rc))
    geom = CellGeometry(nx, ny, nz, lx / nx, span / ny, lz / nz, y_lo, float(lx), float(lz))
    scale = fixed_point_scale(lx, lz, y_hi)
    count, members, slot, cell_of, bad = build_cells(pos, geom, REF_CELL_CAPACITY)
    if bad >= 0:
        raise RuntimeError("neighbour rows: a cell holds more than 64 centres (overlapping spheres?)")
    cells = Cells(count, members, slot, cell_of)
    cand = neighbours_within(pos, geom, cells, rc, False)
    start = np.empty(n + 1, dtype=np.int32)
    deg = np.empty(n, dtype=np.int32)
    _row_starts(cand.count, ROW_SLACK, start)
    hd, ent, nbr = _row_storage(int(start[n]))
    _assemble_rows(pos, cand, start, deg, hd, ent, nbr, scale)
    return Rows(start, deg, hd, ent, nbr, scale, geom, cells)


@njit(cache=True)
def _ref_cell(i, hd, start, geom):
    """Grid cell of sphere i's reference (kept in i's frame, so wrapped here)."""
    r = 2 * start[i] + 3
    lx = geom.lx
    lz = geom.lz
    x = hd[r] % lx
    z = hd[r + 2] % lz
    if x >= lx:
        x = 0.0
    if z >= lz:
        z = 0.0
    return cell_of_point(x, hd[r + 1], z, geom)


@njit(cache=True, inline="always")
def _point_rev(e, ent_at, ent):
    """The back reference of the entry that entry e names is now ent_at."""
    p = meta_rev(ent[e, META])
    ent[p, META] = (ent[p, META] & ((1 << REV_SHIFT) - 1)) | (ent_at << REV_SHIFT)


@njit(cache=True)
def rereference(i, pos, rows, skin):
    """Make sphere i's current position its reference and list again every sphere whose
    reference lies within 1 + skin of it (see the invariant above).

    Parameters
    ----------
    i : int
        The sphere.
    pos : (N, 3) float64 array
        Centres in d, laterally wrapped.
    rows : Rows
        Updated in place.
    skin : float
        The rows' skin, in d.

    Returns
    -------
    bool
        False if a row or a grid cell ran out of room (then the rows must be built afresh).
    """
    start, deg, hd, ent, nbr = rows.start, rows.deg, rows.hd, rows.ent, rows.nbr
    grid = rows.grid
    count, members, slot, cell_of = rows.cells
    b = start[i]
    h = 2 * b
    # its pairs leave the partners' rows (the partner's last entry fills the hole)
    for k in range(b + ROW_HEAD, b + ROW_HEAD + deg[i]):
        j = nbr[k]
        r = meta_rev(ent[k, META])
        last = start[j] + ROW_HEAD + deg[j] - 1
        if r != last:
            for a in range(3):
                ent[r, a] = ent[last, a]
            ent[r, META] = ent[last, META]
            nbr[r] = nbr[last]
            _point_rev(r, r, ent)
        deg[j] -= 1
    deg[i] = 0
    for a in range(3):
        hd[h + 3 + a] = hd[h + a]
    c = _ref_cell(i, hd, start, grid)
    if c != cell_of[i]:
        cell_remove(i, count, members, slot, cell_of)
        if not cell_insert(i, c, count, members, slot, cell_of):
            return False
    nx = grid.nx
    ny = grid.ny
    nz = grid.nz
    lx = grid.lx
    lz = grid.lz
    scale = rows.scale
    rc2 = (1.0 + skin) * (1.0 + skin)
    ix = c % nx
    iz = (c // nx) % nz
    iy = c // (nx * nz)
    xi = hd[h + 3]
    yi = hd[h + 4]
    zi = hd[h + 5]
    for oy in range(-1, 2):
        jy = iy + oy
        if jy < 0 or jy >= ny:
            continue
        for oz in range(-1, 2):
            jz, _ = wrap_cell(iz + oz, nz, lz)
            for ox in range(-1, 2):
                jx, _ = wrap_cell(ix + ox, nx, lx)
                cc = (jy * nz + jz) * nx + jx
                for m in range(count[cc]):
                    j = members[cc, m]
                    if j == i:
                        continue
                    rj = 2 * start[j] + 3
                    dx = hd[rj] - xi
                    dx += image_shift(dx, lx)
                    dy = hd[rj + 1] - yi
                    dz = hd[rj + 2] - zi
                    dz += image_shift(dz, lz)
                    if dx * dx + dy * dy + dz * dz > rc2:
                        continue
                    p = b + ROW_HEAD + deg[i]
                    q = start[j] + ROW_HEAD + deg[j]
                    if p >= start[i + 1] or q >= start[j + 1]:
                        return False
                    # the image of j nearest to i, from the current (wrapped) positions
                    sx = image_shift(pos[j, 0] - pos[i, 0], lx)
                    sz = image_shift(pos[j, 2] - pos[i, 2], lz)
                    _set_entry(p, j, pos[j, 0] + sx, pos[j, 1], pos[j, 2] + sz, ent_meta(q, sx, sz), ent, nbr,
                               scale)
                    _set_entry(q, i, pos[i, 0] - sx, pos[i, 1], pos[i, 2] - sz, ent_meta(p, -sx, -sz), ent, nbr,
                               scale)
                    deg[i] += 1
                    deg[j] += 1
    # nearest first in its own row
    e0 = b + ROW_HEAD
    for q in range(e0 + 1, e0 + deg[i]):
        p = q
        while p > e0 and _d2(hd, ent, h, p - 1, scale) > _d2(hd, ent, h, p, scale):
            _swap_entries(p - 1, p, ent, nbr)
            p -= 1
    return True


@njit(cache=True, inline="always")
def _d2(hd, ent, h, e, scale):
    dx = ent[e, 0] / scale - hd[h]
    dy = ent[e, 1] / scale - hd[h + 1]
    dz = ent[e, 2] / scale - hd[h + 2]
    return dx * dx + dy * dy + dz * dz


@njit(cache=True)
def _swap_entries(e, f, ent, nbr):
    """Swap two entries of one row, keeping the partners' back references."""
    for a in range(3):
        t = ent[e, a]
        ent[e, a] = ent[f, a]
        ent[f, a] = t
    t_m = ent[e, META]
    ent[e, META] = ent[f, META]
    ent[f, META] = t_m
    t_n = nbr[e]
    nbr[e] = nbr[f]
    nbr[f] = t_n
    _point_rev(e, e, ent)
    _point_rev(f, f, ent)
