"""The touching pairs of a frictional bed, kept from step to step as a contact list
in structure-of-arrays blocks, so that both contact laws run as one loop without
branches that the compiler vectorises (four contacts per AVX2 instruction).

Why: evaluated pair by pair inside the neighbour loop, Walton's tangential law is
one long serial chain per contact (normal force, bracket, cube root, update,
Coulomb cap) and the core waits on it; over a block of contacts in separate
arrays the chains of four contacts run side by side (docs/MODELS.md, Cost).

The list is a cache of the canonical history, which stays where the rest of the
code expects it (amax, th per neighbour-list entry; famax, fth per sphere for the
floor): `load` builds the list from it at the start of every kernel call and after
every neighbour-list rebuild, `store` writes it back at the end.  Between the two,
a step
  1. walks the neighbour rows and adds the pairs that started touching and drops
     those that separated (rare events at rest; the slot maps point from a row
     entry to its contact),
  2. gathers separation, relative velocity and summed spin of every contact,
  3. evaluates geometry, the Walton-Braun normal law and the regular case of
     Walton's tangential law over each block (vectorised), then the general law
     for the few contacts outside the regular case,
  4. adds forces and torques to the spheres by walking the rows again, so the
     order of the sums is the order of the rows and does not depend on where
     contacts sit in the list: a run does not depend on how it is split into calls.

Lane c lives in block c // BLOCK at offset c % BLOCK of one flat array; the rows of
a block are at compile-time constant offsets (multiples of ROW), which is what
lets the compiler prove them apart without runtime alias checks.
"""
import math

import numpy as np
from numba import njit

from ..box import nearest_image
from ..contact import walton_tangential, walton_tangential_regular

BLOCK = 1024            # contacts per block
ROW = BLOCK + 8         # a row of a block, padded by one cache line: rows 8 KiB apart would all
                        # fall into the same cache sets and alias in the store buffer (2x slower)
(C_DX, C_DY, C_DZ, C_DVX, C_DVY, C_DVZ, C_WX, C_WY, C_WZ,       # inputs of the step
 C_REACH, C_AM, C_TX, C_TY, C_TZ, C_TMAG, C_TSTAR, C_TFLAG,     # contact distance, history
 C_FX, C_FY, C_FZ, C_CX, C_CY, C_CZ, C_ALPHA, C_REG) = (k * ROW for k in range(25))
ROWS = 25
WIDTH = ROWS * ROW      # a block in the flat storage array
_HISTORY = (C_TX, C_TY, C_TZ, C_TMAG, C_TSTAR, C_TFLAG)    # the order of a history record (kernels.TH)


def allocate(n, cap, max_contacts_per_sphere):
    """Contact storage for n spheres: (S, ci, cj, ck, slot, fslot)."""
    blocks = (n * max_contacts_per_sphere) // BLOCK + 1
    return (np.zeros(blocks * WIDTH), np.zeros(blocks * BLOCK, dtype=np.int32),
            np.zeros(blocks * BLOCK, dtype=np.int32), np.zeros(blocks * BLOCK, dtype=np.int32),
            np.full((n, cap), -1, dtype=np.int32), np.full(n, -1, dtype=np.int32))


@njit(cache=True, error_model="numpy", inline="always")
def _base(q):
    """Offset of contact q's lane in the flat storage (add a row offset C_*).  Flat
    indexing: the same access through a 2D array ran 7x slower in the scatter."""
    b = q // BLOCK
    return b * WIDTH + (q - b * BLOCK)


@njit(cache=True, error_model="numpy")
def _add(S, m, i, j, k, reach, ci, cj, ck, slot, fslot):
    """Append a fresh contact (no history); returns the new count, or -1 when full."""
    if m == ci.shape[0]:
        return -1
    e = _base(m)
    ci[m] = i
    cj[m] = j
    ck[m] = k
    if j >= 0:
        slot[i, k] = m
    else:
        fslot[i] = m
    S[e + C_REACH] = reach
    S[e + C_AM] = 0.0
    for f in _HISTORY:
        S[e + f] = 0.0
    return m + 1


@njit(cache=True, error_model="numpy")
def _drop(S, m, q, ci, cj, ck, slot, fslot, amax, th, famax, fth):
    """Remove contact q (its pair separated): zero its canonical history, move the
    last contact into its place.  Returns the new count."""
    i = ci[q]
    j = cj[q]
    if j >= 0:
        k = ck[q]
        slot[i, k] = -1
        amax[i, k] = 0.0
        for f in range(th.shape[2]):
            th[i, k, f] = 0.0
    else:
        fslot[i] = -1
        famax[i] = 0.0
        for f in range(fth.shape[1]):
            fth[i, f] = 0.0
    last = m - 1
    if q != last:
        eq = _base(q)
        el = _base(last)
        for r in range(ROWS):
            S[eq + r * ROW] = S[el + r * ROW]
        ci[q] = ci[last]
        cj[q] = cj[last]
        ck[q] = ck[last]
        if cj[q] >= 0:
            slot[ci[q], ck[q]] = q
        else:
            fslot[ci[q]] = q
    return last


@njit(cache=True, error_model="numpy")
def load(nb, nbn, amax, th, famax, fth, rad, d, S, ci, cj, ck, slot, fslot):
    """Build the list from the canonical history (alpha_max > 0: in contact), in row
    order.  Returns the number of contacts, or -1 when the storage is full."""
    n = nbn.shape[0]
    m = 0
    for i in range(n):
        fslot[i] = -1
        for k in range(slot.shape[1]):
            slot[i, k] = -1
    for i in range(n):
        if famax[i] > 0.0:
            m = _add(S, m, i, -1, 0, rad, ci, cj, ck, slot, fslot)
            if m < 0:
                return -1
            e = _base(m - 1)
            S[e + C_AM] = famax[i]
            for q in range(len(_HISTORY)):
                S[e + _HISTORY[q]] = fth[i, q]
        for k in range(nbn[i]):
            if amax[i, k] > 0.0:
                m = _add(S, m, i, nb[i, k], k, d, ci, cj, ck, slot, fslot)
                if m < 0:
                    return -1
                e = _base(m - 1)
                S[e + C_AM] = amax[i, k]
                for q in range(len(_HISTORY)):
                    S[e + _HISTORY[q]] = th[i, k, q]
    return m


@njit(cache=True, error_model="numpy")
def store(S, m, ci, cj, ck, amax, th, famax, fth):
    """Write the history of the listed contacts back to the canonical arrays."""
    for q in range(m):
        e = _base(q)
        i = ci[q]
        if cj[q] >= 0:
            k = ck[q]
            amax[i, k] = S[e + C_AM]
            for f in range(len(_HISTORY)):
                th[i, k, f] = S[e + _HISTORY[f]]
        else:
            famax[i] = S[e + C_AM]
            for f in range(len(_HISTORY)):
                fth[i, f] = S[e + _HISTORY[f]]


@njit(cache=True, error_model="numpy")
def _touching_changes(pos, nb, nbn, yf, d, rad, lx, lz, S, m, ci, cj, ck, slot, fslot, amax, th, famax, fth):
    """Step 1: add the pairs (and floor contacts) that touch and are not listed, drop
    the listed ones that no longer touch.  Returns the new count, or -1 when full."""
    d2 = d * d
    for i in range(pos.shape[0]):
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        touching = yi - yf < rad
        if touching != (fslot[i] >= 0):
            if touching:
                m = _add(S, m, i, -1, 0, rad, ci, cj, ck, slot, fslot)
                if m < 0:
                    return -1
            else:
                m = _drop(S, m, fslot[i], ci, cj, ck, slot, fslot, amax, th, famax, fth)
        for k in range(nbn[i]):
            j = nb[i, k]
            dx = nearest_image(xi - pos[j, 0], lx)
            dz = nearest_image(zi - pos[j, 2], lz)
            dy = yi - pos[j, 1]
            touching = dx * dx + dy * dy + dz * dz < d2
            if touching != (slot[i, k] >= 0):
                if touching:
                    m = _add(S, m, i, j, k, d, ci, cj, ck, slot, fslot)
                    if m < 0:
                        return -1
                else:
                    m = _drop(S, m, slot[i, k], ci, cj, ck, slot, fslot, amax, th, famax, fth)
    return m


@njit(cache=True, error_model="numpy")
def _gather(S, m, ci, cj, pos, vel, omg, yf, lx, lz):
    """Step 2: separation i - j (the floor: straight down to it), v_i - v_j, w_i + w_j."""
    for q in range(m):
        e = _base(q)
        i = ci[q]
        j = cj[q]
        if j >= 0:
            S[e + C_DX] = nearest_image(pos[i, 0] - pos[j, 0], lx)
            S[e + C_DY] = pos[i, 1] - pos[j, 1]
            S[e + C_DZ] = nearest_image(pos[i, 2] - pos[j, 2], lz)
            S[e + C_DVX] = vel[i, 0] - vel[j, 0]
            S[e + C_DVY] = vel[i, 1] - vel[j, 1]
            S[e + C_DVZ] = vel[i, 2] - vel[j, 2]
            S[e + C_WX] = omg[i, 0] + omg[j, 0]
            S[e + C_WY] = omg[i, 1] + omg[j, 1]
            S[e + C_WZ] = omg[i, 2] + omg[j, 2]
        else:   # the floor: infinite mass, at rest in the tangent plane, no spin
            S[e + C_DX] = 0.0
            S[e + C_DY] = pos[i, 1] - yf
            S[e + C_DZ] = 0.0
            S[e + C_DVX] = vel[i, 0]
            S[e + C_DVY] = vel[i, 1]
            S[e + C_DVZ] = vel[i, 2]
            S[e + C_WX] = omg[i, 0]
            S[e + C_WY] = omg[i, 1]
            S[e + C_WZ] = omg[i, 2]


@njit(cache=True, error_model="numpy", inline="always")
def _normal_and_slip(B, c, rad, k1, k2, slip_dt):
    """Unit normal (j to i), overlap, Walton-Braun force, new alpha_max and the
    tangential slip increment (v_i - v_j - R (w_i + w_j) x n) dt of lane c."""
    dx = B[C_DX + c]
    dy = B[C_DY + c]
    dz = B[C_DZ + c]
    r = math.sqrt(dx * dx + dy * dy + dz * dz)
    inv_r = 1.0 / r
    nx = dx * inv_r
    ny = dy * inv_r
    nz = dz * inv_r
    alpha = B[C_REACH + c] - r
    # F = max(0, min(K1 alpha, K2 (alpha - alpha0))), alpha_max = max(alpha_max, alpha)
    am = B[C_AM + c]
    fn = k1 * alpha
    fu = k2 * alpha - (k2 - k1) * am
    fn = fn if fn < fu else fu
    fn = fn if fn > 0.0 else 0.0
    am = alpha if alpha > am else am
    wx = B[C_WX + c]
    wy = B[C_WY + c]
    wz = B[C_WZ + c]
    sx = (B[C_DVX + c] - rad * (wy * nz - wz * ny)) * slip_dt
    sy = (B[C_DVY + c] - rad * (wz * nx - wx * nz)) * slip_dt
    sz = (B[C_DVZ + c] - rad * (wx * ny - wy * nx)) * slip_dt
    return nx, ny, nz, alpha, fn, am, sx, sy, sz


@njit(cache=True, error_model="numpy", inline="always")
def _force_and_torque(B, c, fn, nx, ny, nz, tx, ty, tz, rad):
    """Total force on i (j gets the opposite) and R (n x T) (both spheres get minus it)."""
    B[C_FX + c] = fn * nx + tx
    B[C_FY + c] = fn * ny + ty
    B[C_FZ + c] = fn * nz + tz
    B[C_CX + c] = rad * (ny * tz - nz * ty)
    B[C_CY + c] = rad * (nz * tx - nx * tz)
    B[C_CZ + c] = rad * (nx * ty - ny * tx)


@njit(cache=True, error_model="numpy")
def _laws(B, mb, rad, k1, k2, k0, mu, slip_dt):
    """Step 3 over the first mb lanes of one block, without a branch (vectorised).
    Lanes outside the regular case of the tangential law keep their old history
    and are marked (C_REG = 0) for `_laws_general`."""
    for c in range(mb):
        nx, ny, nz, alpha, fn, am, sx, sy, sz = _normal_and_slip(B, c, rad, k1, k2, slip_dt)
        otx = B[C_TX + c]
        oty = B[C_TY + c]
        otz = B[C_TZ + c]
        otm = B[C_TMAG + c]
        ots = B[C_TSTAR + c]
        ofl = B[C_TFLAG + c]
        tx, ty, tz, tm, ts, fl, sl, reg = walton_tangential_regular(
            otx, oty, otz, otm, ots, ofl, fn, nx, ny, nz, sx, sy, sz, mu, k0)
        B[C_TX + c] = tx if reg else otx
        B[C_TY + c] = ty if reg else oty
        B[C_TZ + c] = tz if reg else otz
        B[C_TMAG + c] = tm if reg else otm
        B[C_TSTAR + c] = ts if reg else ots
        B[C_TFLAG + c] = fl if reg else ofl
        B[C_REG + c] = 1.0 if reg else 0.0
        B[C_AM + c] = am
        B[C_ALPHA + c] = alpha
        _force_and_torque(B, c, fn, nx, ny, nz, tx, ty, tz, rad)


@njit(cache=True, error_model="numpy")
def _laws_general(B, mb, rad, k1, k2, k0, mu, slip_dt):
    """Step 3, second part: the general tangential law where the regular case did not apply."""
    for c in range(mb):
        if B[C_REG + c] == 0.0:
            nx, ny, nz, alpha, fn, am, sx, sy, sz = _normal_and_slip(B, c, rad, k1, k2, slip_dt)
            tx, ty, tz, tm, ts, fl, sl = walton_tangential(
                B[C_TX + c], B[C_TY + c], B[C_TZ + c], B[C_TMAG + c], B[C_TSTAR + c], B[C_TFLAG + c],
                fn, nx, ny, nz, sx, sy, sz, mu, k0)
            B[C_TX + c] = tx
            B[C_TY + c] = ty
            B[C_TZ + c] = tz
            B[C_TMAG + c] = tm
            B[C_TSTAR + c] = ts
            B[C_TFLAG + c] = fl
            _force_and_torque(B, c, fn, nx, ny, nz, tx, ty, tz, rad)


@njit(cache=True, error_model="numpy")
def forces(pos, vel, omg, frc, trq, nb, nbn, amax, th, famax, fth, S, ci, cj, ck, slot, fslot, m,
           yf, slip_dt, d, rad, k1, k2, k0, mu, lx, lz, seen):
    """One force evaluation over the contact list (steps 1-4 of the module docstring):
    adds contact forces to frc and torques to trq.  seen = [largest overlap, i, j]
    is updated.  Returns the new number of contacts, or -1 when the storage is full."""
    m = _touching_changes(pos, nb, nbn, yf, d, rad, lx, lz, S, m, ci, cj, ck, slot, fslot,
                          amax, th, famax, fth)
    if m < 0:
        return -1
    _gather(S, m, ci, cj, pos, vel, omg, yf, lx, lz)
    for b in range((m + BLOCK - 1) // BLOCK):
        mb = min(BLOCK, m - b * BLOCK)
        block = S[b * WIDTH:(b + 1) * WIDTH]
        _laws(block, mb, rad, k1, k2, k0, mu, slip_dt)
        _laws_general(block, mb, rad, k1, k2, k0, mu, slip_dt)
    # step 4 in row order: the floor (k = -1), then the row's partners.  Written out
    # here: an inlined helper taking frc and trq counted references on every call
    # and made this loop seven times slower.
    worst = seen[0]
    for i in range(pos.shape[0]):
        for k in range(-1, nbn[i]):
            if k < 0:
                q = fslot[i]
                j = -1
            else:
                q = slot[i, k]
                j = nb[i, k]
            if q < 0:
                continue
            e = _base(q)
            fx = S[e + C_FX]
            fy = S[e + C_FY]
            fz = S[e + C_FZ]
            cx = S[e + C_CX]
            cy = S[e + C_CY]
            cz = S[e + C_CZ]
            frc[i, 0] += fx
            frc[i, 1] += fy
            frc[i, 2] += fz
            trq[i, 0] -= cx
            trq[i, 1] -= cy
            trq[i, 2] -= cz
            if j >= 0:
                frc[j, 0] -= fx
                frc[j, 1] -= fy
                frc[j, 2] -= fz
                trq[j, 0] -= cx
                trq[j, 1] -= cy
                trq[j, 2] -= cz
            alpha = S[e + C_ALPHA]
            if alpha > worst:
                worst = alpha
                seen[0] = alpha
                seen[1] = i
                seen[2] = j
    return m
