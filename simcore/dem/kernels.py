"""The DEM hot loops: velocity Verlet and the contact forces (the neighbour lists
they run over are built in simcore.dem.neighbours).

Data layout (all C-contiguous, one array per physical quantity):
    pos, vel, frc            (N, 3) float64   centre, velocity, force (gravity included)
    omg, trq                 (N, 3) float64   spin, torque                [friction only]
    ref                      (N, 3) float64   positions at the last neighbour-list build
    nb                       (N, CAP) int32   half neighbour list: partners j > i within d + skin
    nbn                      (N,) int32       entries in use per row
    amax                     (N, CAP) float64 alpha_max of the pair (i, nb[i, k]); 0 = no contact
    th                       (N, CAP, TH)     tangential history [tx, ty, tz, |T|, T*/(mu N), flag]
                                               of the pair                 [friction only]
    famax                    (N,) float64     alpha_max of the sphere-floor contact
    fth                      (N, TH)          tangential history of the floor contact [friction only]

Because the list is a half list ordered by index, the pair (i, j), i < j, lives
in row i before and after every rebuild, so carrying history across a rebuild
is a search within one short row.  History is zeroed when a pair separates
(alpha <= 0), so only touching pairs carry any.

The scalar parameters travel in one float64 vector `P` (indices below) so the
kernel signatures stay short; `D` is a small float64 vector the kernels report
into (maximum overlap, rebuilds of both lists, error codes).

The floor contact of each sphere is a per-sphere contact, not a neighbour-list
entry: n = +y, alpha = d/2 - (y - y_floor(t)), infinite mass.

With friction the forces are evaluated over a contact list
(simcore.dem.contact_list): the near pairs and floor contacts in structure-of-arrays
blocks, built from amax/th/famax/fth after the first drift of every call, after
every neighbour-list rebuild and when a pair outside it has come close,
and written back before returning, so that the two contact laws run as one
vectorised loop; the spheres' state runs packed (kin, ft) inside the call.  The
arrays above stay the state (what checkpoints, the census and the tests read).
mu = 0 keeps the single pass below.

Velocity Verlet, with forces evaluated after the drift: the slip increment of a
contact is dt times the relative tangential velocity at the half step, which
is the relative displacement over the step.  The closing half kick of a step is
done in the same pass as the opening half kick of the next one, as two separate
additions, so the arithmetic does not depend on how a run is split into calls.
"""
import math

import numpy as np
from numba import njit

from ..box import nearest_image
from .laws import SLIDING_TOLERANCE, TH, T_MAG
from .neighbours import rebuild
from . import contact_list as C


# indices into P
P_D, P_R, P_M, P_INV_M, P_INV_I, P_K1, P_K2, P_K0, P_MU, P_G = range(10)
P_LX, P_LZ, P_RC, P_REBUILD2, P_DT, P_AMP, P_OMEGA, P_TMOTION, P_OVERLAP_LIMIT, P_MARGIN = range(10, 20)
NP = 20

# indices into D
D_MAX_ALPHA, D_MAX_I, D_MAX_J, D_REBUILDS, D_ERROR, D_ERR_I, D_ERR_J, D_ERR_STEP, D_LIST_BUILDS, D_LIST_CHECKS = range(10)
ND = 10
ERR_NONE, ERR_OVERLAP, ERR_OVERFLOW, ERR_CONTACTS = 0, 1, 2, 3


@njit(cache=True, error_model="numpy")
def floor_height(t, amp, omega, t_motion):
    """y_floor(t) = a sin(omega t) for 0 <= t < t_motion, else 0."""
    if 0.0 <= t < t_motion:
        return amp * math.sin(omega * t)
    return 0.0


@njit(cache=True, error_model="numpy")
def _rebuild_lists(pos, ref, nb, nbn, amax, th, frictional, P, D, step):
    """Rebuild the neighbour lists within a run; False (and the overflow flagged in D at
    `step`) when a row overflowed."""
    bad = rebuild(pos, ref, P[P_LX], P[P_LZ], P[P_RC], nb, nbn, amax, th, frictional)
    D[D_REBUILDS] += 1
    if bad >= 0:
        D[D_ERROR] = ERR_OVERFLOW
        D[D_ERR_I] = bad
        D[D_ERR_STEP] = step
        return False
    return True


# --- forces ----------------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _overlap_seen(D, alpha, i, j):
    if alpha > D[D_MAX_ALPHA]:
        D[D_MAX_ALPHA] = alpha
        D[D_MAX_I] = i
        D[D_MAX_J] = j


@njit(cache=True, error_model="numpy")
def forces_frictionless(pos, frc, nb, nbn, amax, famax, yf, P, D):
    """Add the contact forces to frc (which holds gravity on entry).  No tangential
    force, no torque, no tangential history."""
    n = pos.shape[0]
    d = P[P_D]
    rad = P[P_R]
    k1 = P[P_K1]
    k2 = P[P_K2]
    dk = k2 - k1
    lx = P[P_LX]
    lz = P[P_LZ]
    d2 = d * d
    amax_seen = D[D_MAX_ALPHA]
    for i in range(n):
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        fxi = 0.0
        fyi = 0.0
        fzi = 0.0
        # floor
        alpha = rad - (yi - yf)
        if alpha > 0.0:
            am = famax[i]
            if alpha >= am:
                fn = k1 * alpha
                famax[i] = alpha
            else:
                fn = k2 * alpha - dk * am
                if fn < 0.0:
                    fn = 0.0
            fyi += fn
            if alpha > amax_seen:
                amax_seen = alpha
                _overlap_seen(D, alpha, i, -1)
        elif famax[i] != 0.0:
            famax[i] = 0.0
        for k in range(nbn[i]):
            j = nb[i, k]
            dx = nearest_image(xi - pos[j, 0], lx)
            dz = nearest_image(zi - pos[j, 2], lz)
            dy = yi - pos[j, 1]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 >= d2:
                if amax[i, k] != 0.0:
                    amax[i, k] = 0.0
                continue
            r = math.sqrt(r2)
            alpha = d - r
            am = amax[i, k]
            if alpha >= am:
                fn = k1 * alpha
                amax[i, k] = alpha
            else:
                fn = k2 * alpha - dk * am
                if fn < 0.0:
                    fn = 0.0
            if alpha > amax_seen:
                amax_seen = alpha
                _overlap_seen(D, alpha, i, j)
            s = fn / r
            fx = s * dx
            fy = s * dy
            fz = s * dz
            fxi += fx
            fyi += fy
            fzi += fz
            frc[j, 0] -= fx
            frc[j, 1] -= fy
            frc[j, 2] -= fz
        frc[i, 0] += fxi
        frc[i, 1] += fyi
        frc[i, 2] += fzi


# --- time stepping -----------------------------------------------------------

@njit(cache=True, error_model="numpy")
def _set_gravity(frc, weight):
    for i in range(frc.shape[0]):
        frc[i, 0] = 0.0
        frc[i, 1] = -weight
        frc[i, 2] = 0.0


@njit(cache=True, error_model="numpy")
def initial_forces_frictionless(pos, frc, nb, nbn, amax, famax, yf, P, D):
    _set_gravity(frc, P[P_M] * P[P_G])
    forces_frictionless(pos, frc, nb, nbn, amax, famax, yf, P, D)


@njit(cache=True, error_model="numpy")
def _pack(pos, vel, omg, frc, trq, kin, ft):
    """The spheres' state into the kernel's packed copies (simcore.dem.contact_list.allocate)."""
    for i in range(pos.shape[0]):
        for a in range(3):
            kin[i, C.K_POS + a] = pos[i, a]
            kin[i, C.K_VEL + a] = vel[i, a]
            kin[i, C.K_OMG + a] = omg[i, a]
            ft[i, C.F_FRC + a] = frc[i, a]
            ft[i, C.F_TRQ + a] = trq[i, a]


@njit(cache=True, error_model="numpy")
def _unpack(kin, ft, pos, vel, omg, frc, trq):
    for i in range(pos.shape[0]):
        for a in range(3):
            pos[i, a] = kin[i, C.K_POS + a]
            vel[i, a] = kin[i, C.K_VEL + a]
            omg[i, a] = kin[i, C.K_OMG + a]
            frc[i, a] = ft[i, C.F_FRC + a]
            trq[i, a] = ft[i, C.F_TRQ + a]


@njit(cache=True, error_model="numpy")
def _build_contacts(kin, nb, nbn, amax, th, famax, fth, S, ci, cj, ck, yf, P, D):
    """The contact list at the present positions: its lanes and pair lanes (m, mp),
    or m = -1 (and ERR_CONTACTS in D) when full."""
    m, mp = C.build(kin, nb, nbn, amax, th, famax, fth, yf, P[P_R], P[P_D], P[P_MARGIN], P[P_LX], P[P_LZ],
                    S, ci, cj, ck)
    D[D_LIST_BUILDS] += 1
    if m < 0:
        D[D_ERROR] = ERR_CONTACTS
    return m, mp


@njit(cache=True, error_model="numpy")
def _contact_forces(kin, ft, S, W, ci, cj, mp, m, yf, slip_dt, P, D):
    """Add the force and torque of every listed contact to ft (steps 1-3 of
    simcore.dem.contact_list); the largest overlap seen goes into D."""
    q, alpha = C.forces(S, W, mp, m, ci, cj, kin, ft, yf, slip_dt, P[P_R], P[P_D], P[P_LX], P[P_LZ],
                        P[P_K1], P[P_K2], P[P_K0], P[P_MU],
                        D[D_MAX_ALPHA])
    if q >= 0:
        _overlap_seen(D, alpha, ci[q], C.partner(cj[q]) if q < mp else -1)


@njit(cache=True, error_model="numpy")
def _kick_drift(kin, ft, ref, P, close, open_next):
    """Velocity Verlet around the force evaluation, on the packed state:
      close:     the closing half kick of the step just evaluated;
      open_next: the opening half kick and the drift of the next step, then the
                 force reset to gravity and the torque to 0 for its evaluation.
    Returns (largest squared displacement since the neighbour-list build, squared
    diagonal of the box of displacements since the contact-list build, the lowest
    vertical one); zeros unless open_next."""
    n = kin.shape[0]
    dt = P[P_DT]
    hdt = 0.5 * dt
    inv_m = P[P_INV_M]
    inv_i = P[P_INV_I]
    weight = P[P_M] * P[P_G]
    maxd2 = 0.0
    lo_x = lo_y = lo_z = 0.0
    hi_x = hi_y = hi_z = 0.0
    for i in range(n):
        # in locals: stores to one array would make the compiler reload the others
        fx = ft[i, C.F_FRC]
        fy = ft[i, C.F_FRC + 1]
        fz = ft[i, C.F_FRC + 2]
        tx = ft[i, C.F_TRQ]
        ty = ft[i, C.F_TRQ + 1]
        tz = ft[i, C.F_TRQ + 2]
        vx = kin[i, C.K_VEL]
        vy = kin[i, C.K_VEL + 1]
        vz = kin[i, C.K_VEL + 2]
        wx = kin[i, C.K_OMG]
        wy = kin[i, C.K_OMG + 1]
        wz = kin[i, C.K_OMG + 2]
        # the closing half kick of this step and the opening one of the next, as two
        # additions (the same arithmetic as a run split between them)
        for _ in range(close + open_next):
            vx += hdt * fx * inv_m
            vy += hdt * fy * inv_m
            vz += hdt * fz * inv_m
            wx += hdt * tx * inv_i
            wy += hdt * ty * inv_i
            wz += hdt * tz * inv_i
        if open_next:
            px = kin[i, C.K_POS] + dt * vx
            py = kin[i, C.K_POS + 1] + dt * vy
            pz = kin[i, C.K_POS + 2] + dt * vz
            kin[i, C.K_POS] = px
            kin[i, C.K_POS + 1] = py
            kin[i, C.K_POS + 2] = pz
            ft[i, C.F_FRC] = 0.0
            ft[i, C.F_FRC + 1] = -weight
            ft[i, C.F_FRC + 2] = 0.0
            ft[i, C.F_TRQ] = 0.0
            ft[i, C.F_TRQ + 1] = 0.0
            ft[i, C.F_TRQ + 2] = 0.0
            ex = px - ref[i, 0]
            ey = py - ref[i, 1]
            ez = pz - ref[i, 2]
            e2 = ex * ex + ey * ey + ez * ez
            maxd2 = e2 if e2 > maxd2 else maxd2
            ux = px - kin[i, C.K_REF]
            uy = py - kin[i, C.K_REF + 1]
            uz = pz - kin[i, C.K_REF + 2]
            lo_x = ux if ux < lo_x else lo_x
            hi_x = ux if ux > hi_x else hi_x
            lo_y = uy if uy < lo_y else lo_y
            hi_y = uy if uy > hi_y else hi_y
            lo_z = uz if uz < lo_z else lo_z
            hi_z = uz if uz > hi_z else hi_z
        kin[i, C.K_VEL] = vx
        kin[i, C.K_VEL + 1] = vy
        kin[i, C.K_VEL + 2] = vz
        kin[i, C.K_OMG] = wx
        kin[i, C.K_OMG + 1] = wy
        kin[i, C.K_OMG + 2] = wz
    spread2 = (hi_x - lo_x) ** 2 + (hi_y - lo_y) ** 2 + (hi_z - lo_z) ** 2
    return maxd2, spread2, lo_y


@njit(cache=True, error_model="numpy")
def initial_forces_frictional(pos, vel, omg, frc, trq, nb, nbn, amax, th, famax, fth,
                              S, ci, cj, ck, kin, ft, W, yf, P, D):
    _set_gravity(frc, P[P_M] * P[P_G])
    trq[:, :] = 0.0
    _pack(pos, vel, omg, frc, trq, kin, ft)
    m, mp = _build_contacts(kin, nb, nbn, amax, th, famax, fth, S, ci, cj, ck, yf, P, D)
    if m >= 0:
        _contact_forces(kin, ft, S, W, ci, cj, mp, m, yf, 0.0, P, D)
        C.store(S, mp, m, ci, ck, amax, th, famax, fth)
        _unpack(kin, ft, pos, vel, omg, frc, trq)


@njit(cache=True, error_model="numpy")
def advance_frictionless(pos, vel, frc, ref, nb, nbn, amax, famax, P, D, step0, nsteps):
    """nsteps velocity-Verlet steps of the stage whose step step0 + 1 comes next.
    On entry frc holds the forces of the current positions.  Returns the steps done
    (fewer than nsteps only on an error, reported in D)."""
    n = pos.shape[0]
    dt = P[P_DT]
    hdt = 0.5 * dt
    inv_m = P[P_INV_M]
    weight = P[P_M] * P[P_G]
    lim2 = P[P_REBUILD2]
    limit = P[P_OVERLAP_LIMIT]
    dummy = np.zeros((1, 1, TH))
    for s in range(nsteps):
        maxd2 = 0.0
        for i in range(n):
            if s > 0:   # closing half kick of the previous step
                vel[i, 0] += hdt * frc[i, 0] * inv_m
                vel[i, 1] += hdt * frc[i, 1] * inv_m
                vel[i, 2] += hdt * frc[i, 2] * inv_m
            vel[i, 0] += hdt * frc[i, 0] * inv_m
            vel[i, 1] += hdt * frc[i, 1] * inv_m
            vel[i, 2] += hdt * frc[i, 2] * inv_m
            pos[i, 0] += dt * vel[i, 0]
            pos[i, 1] += dt * vel[i, 1]
            pos[i, 2] += dt * vel[i, 2]
            frc[i, 0] = 0.0
            frc[i, 1] = -weight
            frc[i, 2] = 0.0
            ex = pos[i, 0] - ref[i, 0]
            ey = pos[i, 1] - ref[i, 1]
            ez = pos[i, 2] - ref[i, 2]
            e2 = ex * ex + ey * ey + ez * ez
            if e2 > maxd2:
                maxd2 = e2
        if maxd2 > lim2:
            if not _rebuild_lists(pos, ref, nb, nbn, amax, dummy, False, P, D, step0 + s + 1):
                return s
        t = (step0 + s + 1) * dt
        yf = floor_height(t, P[P_AMP], P[P_OMEGA], P[P_TMOTION])
        forces_frictionless(pos, frc, nb, nbn, amax, famax, yf, P, D)
        if D[D_MAX_ALPHA] > limit:
            D[D_ERROR] = ERR_OVERLAP
            D[D_ERR_I] = D[D_MAX_I]
            D[D_ERR_J] = D[D_MAX_J]
            D[D_ERR_STEP] = step0 + s + 1
            return s + 1
    if nsteps > 0:
        for i in range(n):
            vel[i, 0] += hdt * frc[i, 0] * inv_m
            vel[i, 1] += hdt * frc[i, 1] * inv_m
            vel[i, 2] += hdt * frc[i, 2] * inv_m
    return nsteps


@njit(cache=True, error_model="numpy")
def advance_frictional(pos, vel, omg, frc, trq, ref, nb, nbn, amax, th, famax, fth,
                       S, ci, cj, ck, kin, ft, W, P, D, step0, nsteps):
    """As advance_frictionless, with rotation and Walton's tangential law.  The
    contacts run from a contact list (simcore.dem.contact_list), built from amax/th
    after the first drift, after every neighbour-list rebuild and whenever a pair
    outside it has come close, and written back before returning; the
    spheres' state runs packed in kin and ft, copied back before returning."""
    if nsteps <= 0:
        return 0
    _pack(pos, vel, omg, frc, trq, kin, ft)
    done = _advance_packed(ref, nb, nbn, amax, th, famax, fth, S, ci, cj, ck, kin, ft, W,
                           P, D, step0, nsteps)
    _unpack(kin, ft, pos, vel, omg, frc, trq)
    return done


@njit(cache=True, error_model="numpy")
def _advance_packed(ref, nb, nbn, amax, th, famax, fth, S, ci, cj, ck, kin, ft, W,
                    P, D, step0, nsteps):
    dt = P[P_DT]
    lim2 = P[P_REBUILD2]
    limit = P[P_OVERLAP_LIMIT]
    margin = P[P_MARGIN]
    pos = kin[:, C.K_POS:C.K_POS + 3]       # a view: the neighbour-list rebuild wraps it in place
    # the opening half kick and the drift of the first step
    maxd2, spread2, lowest = _kick_drift(kin, ft, ref, P, False, True)
    m = mp = -1             # no list yet
    yf_built = 0.0
    reach = margin          # how far the spheres may move before the list must be looked at again
    for s in range(nsteps):
        t = (step0 + s + 1) * dt
        yf = floor_height(t, P[P_AMP], P[P_OMEGA], P[P_TMOTION])
        if maxd2 > lim2:
            if m >= 0:
                C.store(S, mp, m, ci, ck, amax, th, famax, fth)
            if not _rebuild_lists(pos, ref, nb, nbn, amax, th, True, P, D, step0 + s + 1):
                return s
            m = -1
        elif m >= 0 and not C.valid(spread2, lowest, yf - yf_built, reach):
            # most of the time no pair outside the list has come close: keep the list and look
            # again from here (a pass over the neighbour rows, far cheaper than a build)
            reach = C.revalidate(kin, nb, nbn, mp, m, ci, ck, yf, P[P_R], P[P_D], P[P_LX], P[P_LZ])
            yf_built = yf
            D[D_LIST_CHECKS] += 1
            if reach < 0.5 * margin:
                C.store(S, mp, m, ci, ck, amax, th, famax, fth)
                m = -1
        if m < 0:
            m, mp = _build_contacts(kin, nb, nbn, amax, th, famax, fth, S, ci, cj, ck, yf, P, D)
            if m < 0:
                D[D_ERR_STEP] = step0 + s + 1
                return s
            yf_built = yf
            reach = margin
        _contact_forces(kin, ft, S, W, ci, cj, mp, m, yf, dt, P, D)
        if D[D_MAX_ALPHA] > limit:
            C.store(S, mp, m, ci, ck, amax, th, famax, fth)
            D[D_ERROR] = ERR_OVERLAP
            D[D_ERR_I] = D[D_MAX_I]
            D[D_ERR_J] = D[D_MAX_J]
            D[D_ERR_STEP] = step0 + s + 1
            return s + 1
        maxd2, spread2, lowest = _kick_drift(kin, ft, ref, P, True, s < nsteps - 1)
    C.store(S, mp, m, ci, ck, amax, th, famax, fth)
    return nsteps


# --- measurements of a state (not in the hot loop) --------------------------

@njit(cache=True, error_model="numpy")
def contact_census(pos, nb, nbn, amax, th, famax, fth, yf, P, frictional):
    """(elastic energy, contacts carrying load, sliding contacts, floor normal force).

    The normal force of each contact is recomputed from its overlap and alpha_max
    without changing them; the elastic energy is the recoverable normal energy
    plus |T|^2 / (2 K0).  A contact slides when |T| >= mu N (1 - 1e-9); with
    mu = 0 there is no tangential force and no contact is counted as sliding."""
    n = pos.shape[0]
    d = P[P_D]
    rad = P[P_R]
    k1 = P[P_K1]
    k2 = P[P_K2]
    k0 = P[P_K0]
    mu = P[P_MU]
    lx = P[P_LX]
    lz = P[P_LZ]
    a_ratio = 1.0 - k1 / k2
    energy = 0.0
    loaded = 0
    sliding = 0
    floor_force = 0.0
    for i in range(n):
        for k in range(nbn[i] + 1):
            if k < nbn[i]:
                j = nb[i, k]
                dx = pos[i, 0] - pos[j, 0]
                dx -= lx * np.rint(dx / lx)
                dz = pos[i, 2] - pos[j, 2]
                dz -= lz * np.rint(dz / lz)
                dy = pos[i, 1] - pos[j, 1]
                alpha = d - math.sqrt(dx * dx + dy * dy + dz * dz)
                am = amax[i, k]
            else:
                alpha = rad - (pos[i, 1] - yf)
                am = famax[i]
            if alpha <= 0.0:
                continue
            if alpha > am:
                am = alpha
            a0 = am * a_ratio
            fn = min(k1 * alpha, k2 * (alpha - a0))
            if fn <= 0.0:
                continue
            energy += 0.5 * k2 * (alpha - a0) * (alpha - a0)
            loaded += 1
            if k == nbn[i]:
                floor_force += fn
            if frictional:
                tm = th[i, k, T_MAG] if k < nbn[i] else fth[i, T_MAG]
                energy += 0.5 * tm * tm / k0
                if tm >= mu * fn * SLIDING_TOLERANCE:
                    sliding += 1
    return energy, loaded, sliding, floor_force
