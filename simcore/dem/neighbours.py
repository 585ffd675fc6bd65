"""The DEM neighbour list: half lists (partners j > i within d + skin) built in
O(N) from a cell grid, periodic in x and z, with the contact history of every
pair that stays listed carried across a rebuild.

Layout (see simcore.dem.kernels): nb (N, CAP) int32 partners, nbn (N,) int32
entries in use, amax (N, CAP) alpha_max and th (N, CAP, TH) tangential history
of the pair (i, nb[i, k]).  Because the list is a half list ordered by index,
the pair (i, j), i < j, lives in row i before and after every rebuild, so
carrying history across a rebuild is a search within one short row.

When the spheres are numbered anew (`DEMSimulation.renumber`, so that memory order
follows space again after the bed has rearranged), `renumbered_lists` moves each
listed pair, with its history, to the row of its lower new number; the list is then
rebuilt as usual.
"""
import numpy as np
from numba import njit

from ..box import nearest_image, wrap_lateral
from ..grid import CellGeometry, cell_of_point
from .laws import TH


@njit(cache=True, error_model="numpy")
def _grid(pos, lx, lz, rc):
    """The CellGeometry (simcore.grid) with cells >= rc.  The vertical span covers the
    spheres, but at most about 4 N / (nx nz) + 4 layers: spheres above it fall into the top layer, which
    catches everything above (correct at any height, memory O(N))."""
    n = pos.shape[0]
    ylo = np.inf
    yhi = -np.inf
    for i in range(n):
        y = pos[i, 1]
        if y < ylo:
            ylo = y
        if y > yhi:
            yhi = y
    nx = max(1, int(lx // rc))
    nz = max(1, int(lz // rc))
    ny = max(1, int((yhi - ylo) // rc))
    ny_cap = 4 * n // (nx * nz) + 4
    if ny > ny_cap:
        ny = ny_cap
        hy = rc
    else:
        hy = max(yhi - ylo, rc) / ny
    return CellGeometry(nx, ny, nz, lx / nx, hy, lz / nz, ylo, lx, lz)


@njit(cache=True, error_model="numpy")
def _neighbour_columns(i, n, out):
    """The distinct columns i - 1, i, i + 1 of a periodic row of n columns into `out`, or
    all n of them when the row is narrower than 3 (a cell would otherwise be visited
    twice); returns how many."""
    if n >= 3:
        out[0] = (i + n - 1) % n
        out[1] = i
        out[2] = (i + 1) % n
        return 3
    for q in range(n):
        out[q] = q
    return n


@njit(cache=True, error_model="numpy")
def neighbour_lists(pos, lx, lz, rc, cap):
    """Half lists (j > i) of all partners within rc, periodic in x and z, in O(N).
    Needs lx, lz >= 2 rc (one periodic image at most) and wrapped positions.
    Returns (nb, nbn, overflow): overflow = -1, or a particle whose row is full."""
    n = pos.shape[0]
    geom = _grid(pos, lx, lz, rc)
    nx = geom.nx
    ny = geom.ny
    nz = geom.nz
    ncell = nx * ny * nz
    cell = np.empty(n, dtype=np.int32)
    start = np.zeros(ncell + 1, dtype=np.int32)
    for i in range(n):
        c = cell_of_point(pos[i, 0], pos[i, 1], pos[i, 2], geom)
        cell[i] = c
        start[c + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int32)
    for i in range(n):
        c = cell[i]
        order[fill[c]] = i
        fill[c] += 1
    nb = np.empty((n, cap), dtype=np.int32)
    nbn = np.zeros(n, dtype=np.int32)
    xs = np.empty(3, dtype=np.int64)
    zs = np.empty(3, dtype=np.int64)
    rc2 = rc * rc
    for i in range(n):
        c = cell[i]
        ix = c % nx
        iz = (c // nx) % nz
        iy = c // (nx * nz)
        mx = _neighbour_columns(ix, nx, xs)
        mz = _neighbour_columns(iz, nz, zs)
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        for jy in range(max(iy - 1, 0), min(iy + 2, ny)):
            for a in range(mz):
                for b in range(mx):
                    cc = (jy * nz + zs[a]) * nx + xs[b]
                    for q in range(start[cc], start[cc + 1]):
                        j = order[q]
                        if j <= i:
                            continue
                        dx = nearest_image(xi - pos[j, 0], lx)
                        dz = nearest_image(zi - pos[j, 2], lz)
                        dy = yi - pos[j, 1]
                        if dx * dx + dy * dy + dz * dz <= rc2:
                            k = nbn[i]
                            if k == cap:
                                return nb, nbn, i
                            nb[i, k] = j
                            nbn[i] = k + 1
    return nb, nbn, -1


@njit(cache=True, error_model="numpy")
def rebuild(pos, ref, lx, lz, rc, nb, nbn, amax, th, frictional):
    """Wrap positions, rebuild the half lists in place and carry the history of
    every pair that is still listed.  Returns -1, or a particle whose row overflowed
    (then nothing has been changed but the lateral wrap)."""
    wrap_lateral(pos, lx, lz)
    cap = nb.shape[1]
    nb2, nbn2, bad = neighbour_lists(pos, lx, lz, rc, cap)
    if bad >= 0:
        return bad
    n = pos.shape[0]
    tmp_a = np.zeros(cap)
    tmp_t = np.zeros((cap, TH))
    for i in range(n):
        m_old = nbn[i]
        for k in range(nbn2[i]):
            j = nb2[i, k]
            found = -1
            for q in range(m_old):
                if nb[i, q] == j:
                    found = q
                    break
            if found >= 0:
                tmp_a[k] = amax[i, found]
                if frictional:
                    for c in range(TH):
                        tmp_t[k, c] = th[i, found, c]
            else:
                tmp_a[k] = 0.0
                if frictional:
                    for c in range(TH):
                        tmp_t[k, c] = 0.0
        for k in range(nbn2[i]):
            nb[i, k] = nb2[i, k]
            amax[i, k] = tmp_a[k]
            if frictional:
                for c in range(TH):
                    th[i, k, c] = tmp_t[k, c]
        nbn[i] = nbn2[i]
    for i in range(n):
        ref[i, 0] = pos[i, 0]
        ref[i, 1] = pos[i, 1]
        ref[i, 2] = pos[i, 2]
    return -1


@njit(cache=True, error_model="numpy")
def renumbered_lists(new_of_old, nb, nbn, amax, th, frictional, nb2, nbn2, amax2, th2):
    """The half lists (nb2, nbn2, amax2, th2) of the same pairs after sphere i is renumbered
    new_of_old[i]: the pair (i, j) lives in the row of the lower of its new numbers.  Its
    tangential history is that of the force on the row's sphere, so where the order of the
    pair flips, T becomes -T (the force on the other sphere); |T|, r* and the branch are
    measured along T and do not change (the slip along T is the same seen from either
    sphere).  Returns -1, or a new row that has no room (nothing usable is then written)."""
    n = nb.shape[0]
    cap = nb.shape[1]
    for i in range(n):
        nbn2[i] = 0
    for i in range(n):
        a = new_of_old[i]
        for k in range(nbn[i]):
            b = new_of_old[nb[i, k]]
            row = a if a < b else b
            q = nbn2[row]
            if q == cap:
                return row
            nb2[row, q] = b if a < b else a
            amax2[row, q] = amax[i, k]
            if frictional:
                sign = 1.0 if a < b else -1.0
                for c in range(3):
                    th2[row, q, c] = sign * th[i, k, c]
                for c in range(3, TH):
                    th2[row, q, c] = th[i, k, c]
            nbn2[row] = q + 1
    return -1
