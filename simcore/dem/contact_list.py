"""The near pairs of a frictional bed, kept as a contact list in structure-of-arrays
blocks, so that both contact laws run as one loop without branches that the
compiler vectorises (four contacts per AVX2 instruction).

Why: evaluated pair by pair inside the neighbour loop, Walton's tangential law is
one long serial chain per contact (normal force, bracket, cube root, update,
Coulomb cap) and the core waits on it; over a block of contacts in separate
arrays the chains of four contacts run side by side (docs/decisions/).

The list holds every pair of the neighbour list closer than d + margin (and every
floor contact closer than d/2 + margin), touching or not, and stays fixed until
the spheres have moved far enough that a pair outside it could touch
(`valid`).  Then the pairs outside it are measured (`revalidate`): if none is
closer than d + margin/2 the list stays as it is, with that gap as the distance
the spheres may move from here; otherwise, as after every neighbour-list rebuild
and after the first drift of every kernel call, it is built again.  Between builds
nothing is added or dropped, so a step has no per-pair contact test; a listed pair
that does not touch gets zero force and zero history from the same branch-free
loop, which is exactly what the canonical history holds for a pair that does not
touch.

The list is a cache of the canonical history, which stays where the rest of the
code expects it (amax, th per neighbour-list entry; famax, fth per sphere for the
floor): `build` takes it from there, `store` writes it back.  Layout: the mp
pair lanes row by row in neighbour-list order, then the floor lanes, m lanes in
all; lane q is sphere ci[q] with partner cj[q] = nb[ci[q], ck[q]] (a floor lane
has cj = ci and is known by q >= mp; unsigned indices: the compiler then drops
its negative-index fix-ups).  A step (`forces`), block by block,
  1. gathers separation, relative velocity and summed spin of every lane
     (`_gather_block`; the periodic image of a pair is fixed at the build),
  2. evaluates geometry, the Walton-Braun normal law and the regular case of
     Walton's tangential law over the block (vectorised, `_laws_block`), then the
     general law for the few touching contacts outside the regular case
     (`_laws_general`),
  3. adds the block's forces and torques to the spheres in list order (the floor
     lanes follow the last pair lane), so the order of every sum is the order of
     the neighbour rows: a run does not depend on when the list was built, nor on
     how it is split into calls.

Lane c lives in block c // BLOCK at offset c % BLOCK.  What a lane keeps from step to
step (its history: KEPT rows) is in the flat array S;
what only a step needs (its inputs, forces, overlap: TEMP rows) is in W, one block
that every block reuses, so those rows stay in the L2 cache instead of streaming
to and from DRAM on large beds.  Within S's blocks and W the rows are at
compile-time constant offsets (multiples of ROW), which is what lets the compiler
prove them apart without runtime alias checks.  What is fixed from build to build and
known otherwise is not a row: a pair's periodic image, -L, 0 or +L in x and in z, is two
bit codes above the partner's number in cj, and the contact distance is d for the pair
lanes and d/2 for the floor lanes after them.  On large beds S streams from DRAM every
step, and three read-only rows of the ten were a quarter of what it read.  Nor is the
branch flag of the tangential history (+1, -1, or 0 for a lane that does not touch) a
row of its own: it is the sign of the |T| row (`_signed_magnitude`), a row of 8 bytes
per lane less to read and write every step.
"""
import math

import numpy as np
from numba import njit

from ..box import nearest_image, shift_code, code_shift
from ..intrinsics import fma
from .laws import walton_tangential_irregular, walton_tangential_regular, T_MAG, T_STAR, T_FLAG

BLOCK = 1024            # lanes per block
ROW = BLOCK + 8         # a row of a block, padded by one cache line: rows 8 KiB apart would all
                        # fall into the same cache sets and alias in the store buffer
KEPT, TEMP = 6, 17
# rows of a block of S, kept from step to step (the history: alpha_max, T, |T| signed by
# the branch flag, r*) ...
C_AM, C_TX, C_TY, C_TZ, C_TMAG, C_TSTAR = (k * ROW for k in range(KEPT))
# ... and rows of the working block W, which only a step needs
(C_DX, C_DY, C_DZ, C_DVX, C_DVY, C_DVZ, C_WX, C_WY, C_WZ,       # inputs of the step
 C_FX, C_FY, C_FZ, C_CX, C_CY, C_CZ, C_ALPHA, C_REG) = (k * ROW for k in range(TEMP))
WIDTH = KEPT * ROW      # a block in the flat storage array S


PARTNER_BITS = 28       # cj = partner | (x shift code) << 28 | (z shift code) << 30, codes 0, 1, 2 for -L, 0, +L
PARTNER = np.uint32((1 << PARTNER_BITS) - 1)

K_POS, K_VEL, K_OMG, K_REF = 0, 3, 6, 9     # columns of `kin`
F_FRC, F_TRQ = 0, 3                         # columns of `ft`


def allocate(n, max_lanes_per_sphere):
    """Contact-list storage for n spheres: (S, ci, cj, ck, kin, ft, W).

    S holds the rows every lane keeps (KEPT of them per block), W the rows of one
    block that only a step needs (TEMP of them).

    kin (n, 12) and ft (n, 8) are the kernel's packed copies of the spheres'
    state: position, velocity, spin and position at the last build of the list
    (columns K_*), force and torque (F_*).  One sphere's record is one or two
    cache lines instead of five arrays; the gather and scatter, which visit the
    spheres of each pair in no particular order, run faster on them."""
    if n > PARTNER:
        raise ValueError(f"contact list: {n} spheres are more than the {int(PARTNER)} a lane can name")
    lanes = n * max_lanes_per_sphere
    blocks = lanes // BLOCK + 1
    return (np.zeros(blocks * WIDTH), np.zeros(lanes, dtype=np.uint32),
            np.zeros(lanes, dtype=np.uint32), np.zeros(lanes, dtype=np.int32),
            np.zeros((n, 12)), np.zeros((n, 8)), np.zeros(TEMP * ROW))


@njit(cache=True, error_model="numpy", inline="always")
def _base(q):
    """Offset of lane q in the flat storage (add a row offset C_*).  Flat indexing:
    the same access through a 2D array is much slower in the scatter."""
    b = q // BLOCK
    return b * WIDTH + (q - b * BLOCK)


@njit(cache=True, error_model="numpy", inline="always")
def _lane(q, i, j, k, shift_x, shift_z, ci, cj, ck):
    """Lane q for the pair (i, j = nb[i, k]) with periodic image shifts 0 or +-L, or the
    floor; returns its offset (the history rows are filled by the caller)."""
    ci[q] = i
    cj[q] = j | (shift_code(shift_x) << PARTNER_BITS) | (shift_code(shift_z) << (PARTNER_BITS + 2))
    ck[q] = k
    return _base(q)


@njit(cache=True, error_model="numpy", inline="always")
def partner(p):
    """The partner named by the cj entry p."""
    return p & PARTNER


@njit(cache=True, error_model="numpy", inline="always")
def _coded_shift(p, bit, length):
    """The periodic image shift coded at `bit` of the cj entry p: exactly -length, 0 or
    +length, the value nearest_image(dx, length) - dx had at the build (both differences
    are exact there, by Sterbenz' lemma)."""
    return code_shift(np.int64((p >> bit) & 3), length)     # signed: code - 1 must not wrap


@njit(cache=True, error_model="numpy", inline="always")
def _signed_magnitude(tmag, flag):
    """|T| >= 0 with the sign of the branch flag: +|T| increasing, -|T| (-0.0 for T = 0)
    decreasing, +|T| = +0.0 for a lane that does not touch (flag 0, T = 0)."""
    return math.copysign(tmag, flag)


@njit(cache=True, error_model="numpy", inline="always")
def _branch(signed_tmag):
    """The branch flag of a touching lane from its signed |T|.  Where the lane touched in
    no step before (T = 0, flag 0) this says +1, which the law never reads: a fresh
    contact (|T| = 0) starts on the increasing branch whatever the flag."""
    return math.copysign(1.0, signed_tmag)


@njit(cache=True, error_model="numpy", inline="always")
def _history_in(S, e, alpha_max, record):
    """The canonical history of a contact (alpha_max, a TH record) into the lane at e."""
    S[e + C_AM] = alpha_max
    S[e + C_TX] = record[0]
    S[e + C_TY] = record[1]
    S[e + C_TZ] = record[2]
    S[e + C_TMAG] = _signed_magnitude(record[T_MAG], record[T_FLAG])
    S[e + C_TSTAR] = record[T_STAR]


@njit(cache=True, error_model="numpy", inline="always")
def _history_out(S, e, record):
    """The lane at e's tangential history into record; returns its alpha_max.  A lane
    with alpha_max = 0 did not touch in its last step (a touching one has alpha_max >=
    alpha > 0) and has the flag 0, the others +1 or -1."""
    am = S[e + C_AM]
    st = S[e + C_TMAG]
    record[0] = S[e + C_TX]
    record[1] = S[e + C_TY]
    record[2] = S[e + C_TZ]
    record[T_MAG] = abs(st)
    record[T_STAR] = S[e + C_TSTAR]
    record[T_FLAG] = _branch(st) if am > 0.0 else 0.0
    return am


@njit(cache=True, error_model="numpy")
def build(kin, nb, nbn, amax, th, famax, fth, yf, rad, d, margin, lx, lz, S, ci, cj, ck):
    """The list of the pairs closer than d + margin and the floor contacts closer
    than d/2 + margin, with their canonical history; the reference positions of
    kin are set to the present ones.  Returns the numbers of lanes and of pair
    lanes (m, mp), or (-1, 0) when the storage is full."""
    n = kin.shape[0]
    cap = ci.shape[0]
    m = 0
    reach2 = (d + margin) * (d + margin)
    for i in range(n):
        xi = kin[i, K_POS]
        yi = kin[i, K_POS + 1]
        zi = kin[i, K_POS + 2]
        for k in range(nbn[i]):
            j = nb[i, k]
            dx = xi - kin[j, K_POS]
            dy = yi - kin[j, K_POS + 1]
            dz = zi - kin[j, K_POS + 2]
            # the image is fixed until the next build (positions are wrapped only at
            # neighbour-list rebuilds, which rebuild this list too); sx, sz are 0 or +-L
            sx = nearest_image(dx, lx) - dx
            sz = nearest_image(dz, lz) - dz
            if (dx + sx) ** 2 + dy * dy + (dz + sz) ** 2 < reach2:
                if m == cap:
                    return -1, 0
                _history_in(S, _lane(m, i, j, k, sx, sz, ci, cj, ck), amax[i, k], th[i, k])
                m += 1
        kin[i, K_REF] = xi
        kin[i, K_REF + 1] = yi
        kin[i, K_REF + 2] = zi
    mp = m
    for i in range(n):
        if kin[i, K_POS + 1] - yf < rad + margin:
            if m == cap:
                return -1, 0
            e = _lane(m, i, i, 0, 0.0, 0.0, ci, cj, ck)     # the floor: no partner
            _history_in(S, e, famax[i], fth[i])
            m += 1
    return m, mp


@njit(cache=True, error_model="numpy")
def revalidate(kin, nb, nbn, mp, m, ci, ck, yf, rad, d, lx, lz):
    """The smallest gap, now, of the pairs of the neighbour list and the floor contacts
    that the list does not hold (distance - d, height above the floor - d/2; +inf if it
    holds them all); the reference positions of kin are set to the present ones.  If the
    gap is positive the list, as it is, holds every contact until the spheres have moved
    that far from here (`valid` with the gap as the margin): a pass over the neighbour
    rows that writes nothing, instead of a build that writes every lane."""
    n = kin.shape[0]
    d2_min = math.inf
    h_min = math.inf
    q = 0
    qf = mp
    for i in range(n):
        xi = kin[i, K_POS]
        yi = kin[i, K_POS + 1]
        zi = kin[i, K_POS + 2]
        for k in range(nbn[i]):
            if q < mp and ci[q] == i and ck[q] == k:     # listed (lanes are in row order)
                q += 1
                continue
            j = nb[i, k]
            dx = nearest_image(xi - kin[j, K_POS], lx)
            dy = yi - kin[j, K_POS + 1]
            dz = nearest_image(zi - kin[j, K_POS + 2], lz)
            r2 = dx * dx + dy * dy + dz * dz
            d2_min = r2 if r2 < d2_min else d2_min
        if qf < m and ci[qf] == i:                        # a floor lane (in sphere order)
            qf += 1
        else:
            h = yi - yf - rad
            h_min = h if h < h_min else h_min
        kin[i, K_REF] = xi
        kin[i, K_REF + 1] = yi
        kin[i, K_REF + 2] = zi
    gap = math.sqrt(d2_min) - d
    return h_min if h_min < gap else gap


@njit(cache=True, error_model="numpy")
def store(S, mp, m, ci, ck, amax, th, famax, fth):
    """Write the history of the listed contacts back to the canonical arrays."""
    for q in range(m):
        e = _base(q)
        i = ci[q]
        if q < mp:
            amax[i, ck[q]] = _history_out(S, e, th[i, ck[q]])
        else:
            famax[i] = _history_out(S, e, fth[i])


@njit(cache=True, error_model="numpy")
def valid(spread2, lowest_dy, yf_change, margin):
    """Whether the list still holds every pair and floor contact that can touch.
    spread2 bounds the squared change of any separation since the build (the
    squared diagonal of the box of all displacements: a common translation moves
    no pair closer), lowest_dy is the largest downward displacement of a sphere
    (negative), yf_change how far the floor has risen."""
    return spread2 < margin * margin and lowest_dy - yf_change > -margin


@njit(cache=True, error_model="numpy")
def _gather_block(B, q0, npair, mb, ci, cj, kin, yf, lx, lz):
    """Step 1 for the lanes q0 .. q0 + mb of one block (its step rows B), whose first
    npair are pairs: separation i - j (the floor: straight down to it), v_i - v_j,
    w_i + w_j.  Rows at constant offsets from the block and a loop index from 0 make
    this loop faster than indexing through _base."""
    for c in range(npair):
        i = ci[q0 + c]
        p = cj[q0 + c]
        j = partner(p)
        B[C_DX + c] = (kin[i, 0] - kin[j, 0]) + _coded_shift(p, PARTNER_BITS, lx)
        B[C_DY + c] = kin[i, 1] - kin[j, 1]
        B[C_DZ + c] = (kin[i, 2] - kin[j, 2]) + _coded_shift(p, PARTNER_BITS + 2, lz)
        B[C_DVX + c] = kin[i, 3] - kin[j, 3]
        B[C_DVY + c] = kin[i, 4] - kin[j, 4]
        B[C_DVZ + c] = kin[i, 5] - kin[j, 5]
        B[C_WX + c] = kin[i, 6] + kin[j, 6]
        B[C_WY + c] = kin[i, 7] + kin[j, 7]
        B[C_WZ + c] = kin[i, 8] + kin[j, 8]
    for c in range(npair, mb):  # the floor: infinite mass, at rest in the tangent plane, no spin
        i = ci[q0 + c]
        B[C_DX + c] = 0.0
        B[C_DY + c] = kin[i, 1] - yf
        B[C_DZ + c] = 0.0
        B[C_DVX + c] = kin[i, 3]
        B[C_DVY + c] = kin[i, 4]
        B[C_DVZ + c] = kin[i, 5]
        B[C_WX + c] = kin[i, 6]
        B[C_WY + c] = kin[i, 7]
        B[C_WZ + c] = kin[i, 8]


@njit(cache=True, error_model="numpy", inline="always")
def _reach(c, npair, d, rad):
    """The contact distance of lane c of a block whose first npair lanes are pairs: d for a
    pair, d/2 = rad for the floor (a compare of the loop index, which vectorises)."""
    return d if c < npair else rad


@njit(cache=True, error_model="numpy", inline="always")
def _normal_and_slip(B, H, c, reach, rad, k1, k2, slip_dt):
    """Unit normal (j to i), overlap (reach - distance: reach is d for a pair, d/2 for
    the floor), Walton-Braun force, new alpha_max and the tangential slip increment
    (v_i - v_j - R (w_i + w_j) x n) dt of lane c."""
    dx = B[C_DX + c]
    dy = B[C_DY + c]
    dz = B[C_DZ + c]
    r = math.sqrt(fma(dx, dx, fma(dy, dy, dz * dz)))
    inv_r = 1.0 / r
    nx = dx * inv_r
    ny = dy * inv_r
    nz = dz * inv_r
    alpha = reach - r
    # F = max(0, min(K1 alpha, K2 (alpha - alpha0))), alpha_max = max(alpha_max, alpha)
    am = H[C_AM + c]
    fn = k1 * alpha
    fu = k2 * alpha - (k2 - k1) * am
    fn = fn if fn < fu else fu
    fn = fn if fn > 0.0 else 0.0
    am = alpha if alpha > am else am
    wx = B[C_WX + c]
    wy = B[C_WY + c]
    wz = B[C_WZ + c]
    sx = fma(-rad, fma(wy, nz, -wz * ny), B[C_DVX + c]) * slip_dt
    sy = fma(-rad, fma(wz, nx, -wx * nz), B[C_DVY + c]) * slip_dt
    sz = fma(-rad, fma(wx, ny, -wy * nx), B[C_DVZ + c]) * slip_dt
    return nx, ny, nz, alpha, fn, am, sx, sy, sz


@njit(cache=True, error_model="numpy", inline="always")
def _force_and_torque(B, c, fn, nx, ny, nz, tx, ty, tz, rad):
    """Total force on i (j gets the opposite) and R (n x T) (both spheres get minus it)."""
    B[C_FX + c] = fma(fn, nx, tx)
    B[C_FY + c] = fma(fn, ny, ty)
    B[C_FZ + c] = fma(fn, nz, tz)
    B[C_CX + c] = rad * fma(ny, tz, -nz * ty)
    B[C_CY + c] = rad * fma(nz, tx, -nx * tz)
    B[C_CZ + c] = rad * fma(nx, ty, -ny * tx)


@njit(cache=True, error_model="numpy")
def _laws_block(B, H, mb, npair, d, rad, k1, k2, k0, mu, slip_dt):
    """Step 2 over the first mb lanes of one block (step rows B, kept rows H; the
    first npair are pairs), without a branch (vectorised).
    A lane that does not touch (alpha <= 0) gets zero force and zero history.
    Touching lanes outside the regular case of the tangential law keep their old
    history and are marked (C_REG = 0) for `_laws_general`."""
    for c in range(mb):
        nx, ny, nz, alpha, fn, am, sx, sy, sz = _normal_and_slip(B, H, c, _reach(c, npair, d, rad),
                                                                  rad, k1, k2, slip_dt)
        otx = H[C_TX + c]
        oty = H[C_TY + c]
        otz = H[C_TZ + c]
        ost = H[C_TMAG + c]
        otm = abs(ost)
        ots = H[C_TSTAR + c]
        ofl = _branch(ost)
        tx, ty, tz, tm, ts, fl, sl, reg = walton_tangential_regular(
            otx, oty, otz, otm, ots, ofl, fn, nx, ny, nz, sx, sy, sz, mu, k0)
        touching = alpha > 0.0
        tx = (tx if reg else otx) if touching else 0.0
        ty = (ty if reg else oty) if touching else 0.0
        tz = (tz if reg else otz) if touching else 0.0
        H[C_TX + c] = tx
        H[C_TY + c] = ty
        H[C_TZ + c] = tz
        H[C_TMAG + c] = (_signed_magnitude(tm, fl) if reg else ost) if touching else 0.0
        H[C_TSTAR + c] = (ts if reg else ots) if touching else 0.0
        B[C_REG + c] = 1.0 if reg or not touching else 0.0
        H[C_AM + c] = am if touching else 0.0
        B[C_ALPHA + c] = alpha
        _force_and_torque(B, c, fn, nx, ny, nz, tx, ty, tz, rad)


@njit(cache=True, error_model="numpy")
def _laws_general(B, H, mb, npair, d, rad, k1, k2, k0, mu, slip_dt):
    """Step 2, second part: the general tangential law where the regular case did not apply."""
    for c in range(mb):
        if B[C_REG + c] == 0.0:
            nx, ny, nz, alpha, fn, am, sx, sy, sz = _normal_and_slip(B, H, c, _reach(c, npair, d, rad),
                                                                      rad, k1, k2, slip_dt)
            st = H[C_TMAG + c]
            tx, ty, tz, tm, ts, fl, sl = walton_tangential_irregular(
                H[C_TX + c], H[C_TY + c], H[C_TZ + c], abs(st), H[C_TSTAR + c], _branch(st),
                fn, nx, ny, nz, sx, sy, sz, mu, k0)
            H[C_TX + c] = tx
            H[C_TY + c] = ty
            H[C_TZ + c] = tz
            H[C_TMAG + c] = _signed_magnitude(tm, fl)
            H[C_TSTAR + c] = ts
            _force_and_torque(B, c, fn, nx, ny, nz, tx, ty, tz, rad)


@njit(cache=True, error_model="numpy")
def forces(S, B, mp, m, ci, cj, kin, ft, yf, slip_dt, rad, d, lx, lz, k1, k2, k0, mu, worst):
    """Steps 1-3, one block at a time: its lanes gathered into the working block B (W of
    `allocate`), both laws evaluated (reading and writing the history in S), its forces
    added to the spheres.  Each block's step rows are written and read again while they
    are in the L2 cache, and of S only the kept rows are read and the history written
    (in three passes over the whole list, all 27 rows streamed to and from DRAM on
    large beds).  The sums go in list order, the pair lanes and then the floor lanes after
    them (from the block of the last pairs on): a lane that does not touch adds exact
    zeros, so the order of the sums is the order of the rows, whatever lanes the list
    holds and however a run is split into calls.  Returns the lane with the largest
    overlap and that overlap if it exceeds `worst`, else (-1, worst)."""
    q_worst = -1
    for b in range((m + BLOCK - 1) // BLOCK):
        H = S[b * WIDTH:(b + 1) * WIDTH]
        q0 = b * BLOCK
        mb = min(BLOCK, m - q0)
        npair = max(0, min(mb, mp - q0))
        _gather_block(B, q0, npair, mb, ci, cj, kin, yf, lx, lz)
        _laws_block(B, H, mb, npair, d, rad, k1, k2, k0, mu, slip_dt)
        _laws_general(B, H, mb, npair, d, rad, k1, k2, k0, mu, slip_dt)
        for c in range(npair):
            i = ci[q0 + c]
            j = partner(cj[q0 + c])
            fx = B[C_FX + c]
            fy = B[C_FY + c]
            fz = B[C_FZ + c]
            cx = B[C_CX + c]
            cy = B[C_CY + c]
            cz = B[C_CZ + c]
            ft[i, 0] += fx
            ft[i, 1] += fy
            ft[i, 2] += fz
            ft[i, 3] -= cx
            ft[i, 4] -= cy
            ft[i, 5] -= cz
            ft[j, 0] -= fx
            ft[j, 1] -= fy
            ft[j, 2] -= fz
            ft[j, 3] -= cx
            ft[j, 4] -= cy
            ft[j, 5] -= cz
            if B[C_ALPHA + c] > worst:
                worst = B[C_ALPHA + c]
                q_worst = q0 + c
        for c in range(npair, mb):     # floor lanes: after every pair lane
            i = ci[q0 + c]
            ft[i, 0] += B[C_FX + c]
            ft[i, 1] += B[C_FY + c]
            ft[i, 2] += B[C_FZ + c]
            ft[i, 3] -= B[C_CX + c]
            ft[i, 4] -= B[C_CY + c]
            ft[i, 5] -= B[C_CZ + c]
            if B[C_ALPHA + c] > worst:
                worst = B[C_ALPHA + c]
                q_worst = q0 + c
    return q_worst, worst
