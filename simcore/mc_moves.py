"""The trial moves of the hard-sphere MC, in units of d, m g d.

A trial move picks a sphere at random and displaces it uniformly in a cube of
half-side delta; it is rejected if the sphere would cross the floor
(y' < 1/2) or overlap another sphere (centre distance < 1).  An uphill move
(dy > 0) is then accepted with probability exp(-beta dy); at beta = inf it is
rejected outright and no exponential is evaluated.  Cheap rejections come
first: floor, then energy, and only then the neighbour search.  After every
move the step-size rule (`_adapt_step`) may shrink delta.

Two kernels make the same decisions from the same uniforms: `mc_steps` draws
nothing itself and searches the 27 cells around the trial position
(simcore/grid.py); `mc_steps_rows` draws numpy's PCG64 stream inside the kernel
and tests against the neighbour rows (simcore/rows.py).
"""
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .box import image_shift, wrap_once
from .grid import cell_of_point, cell_insert, cell_remove, unit_sphere_overlaps
from .intrinsics import prefetch_row, prefetch_item, store_entry
from .rng import pcg64_jumps, pcg64_advance, pcg64_uniform
from .rows import (Rows, build_neighbour_rows, rereference, fixed_point_band, to_fixed, ent_meta, meta_rev,
                   meta_shift_x, meta_shift_z, reverse_meta, ROW_HEAD, META, FIXED_LIMIT)

ROW_MARGIN = 0.2       # skin of the rows = ROW_MARGIN + 2 sqrt(3) delta at their build
PREFETCH_AHEAD = 8     # trials: the row of trial t + PREFETCH_AHEAD is fetched during trial t,
                       # its start[] entry during trial t - PREFETCH_AHEAD (a power of 2)
assert PREFETCH_AHEAD & (PREFETCH_AHEAD - 1) == 0


@njit(cache=True, inline="always")
def skin_for(margin, delta):
    """The skin (d) of rows built at step size delta (d): a sphere may drift margin / 2 from
    its reference before its trial positions (up to sqrt(3) delta further) leave the skin."""
    return margin + 2.0 * math.sqrt(3.0) * delta


def row_skin(delta):
    """skin_for the settle's margin, ROW_MARGIN: the skin (d) of rows for step size delta (d)."""
    return skin_for(ROW_MARGIN, delta)


def row_jumps(words, ncol):
    """The jumps the rows kernel takes.

    Parameters
    ----------
    words : uint64 array
        A PCG64 state from pcg64_load.
    ncol : int
        Uniforms per trial (4 at beta = inf, 5 otherwise).

    Returns
    -------
    uint64 array
        pcg64_jumps up to the first uniform of trial 2 PREFETCH_AHEAD.
    """
    return pcg64_jumps(words, ncol * (2 * PREFETCH_AHEAD + 1))


@njit(cache=True, inline="always")
def skin_outgrown(skin, margin, delta):
    """True once delta has shrunk the skin the rows need (margin + 2 sqrt(3) delta) below
    3/4 of the skin they were built with: rows that wide list partners no trial can reach
    (~15 instead of ~9 per sphere at delta = 0.001 after a build at 0.1), which every trial
    reads and every accepted move writes, so they are built afresh."""
    return skin_for(margin, delta) < 0.75 * skin


class RowMoves(NamedTuple):
    """What mc_steps_rows did, and the rows to carry on with."""
    delta: float           # the step size after the moves, in d
    accepted: int          # moves accepted
    builds: int            # builds of the rows
    rereferenced: int      # spheres re-referenced
    skin: float            # the present rows' skin, in d
    rows: Rows             # the present rows


class Adaptation(NamedTuple):
    """The step-size rule: at the end of every `interval` steps in which fewer than
    `acceptance` of the moves were accepted, delta shrinks by `factor`, not below
    `delta_min` (in d)."""
    interval: int
    factor: float
    acceptance: float
    delta_min: float


@njit(cache=True, inline="always")
def _adapt_step(delta, w_steps, w_accepted, adapt):
    """The step-size rule, after one more step: (w_steps, w_accepted) are the steps
    before it and the moves accepted (this one included) of the current interval; at its
    end, delta shrinks by adapt_factor (not below delta_min) when fewer than
    adapt_acceptance of its steps were accepted.  Returns (delta, w_steps, w_accepted).
    The kernels keep the counts in locals and store them to `window` once per call: a
    store per trial into the array, behind an accepted move's partner writes that miss
    the cache, held up the MC rows kernel."""
    w_steps += 1
    if w_steps == adapt.interval:
        if w_accepted < adapt.acceptance * adapt.interval:
            delta = max(delta * adapt.factor, adapt.delta_min)
        w_steps = 0
        w_accepted = 0
    return delta, w_steps, w_accepted


@njit(cache=True)
def mc_steps(pos, geom, cells, rnd, delta, beta, window, adapt):
    """One trial move per row of `rnd` on the cell grid.

    Parameters
    ----------
    pos : (N, 3) float64 array
        Centres in d, laterally wrapped; updated in place.
    geom : CellGeometry
    cells : Cells
        The grid of `pos` (cell side >= 1 d), updated in place.
    rnd : (T, 4 or 5) float64 array
        The uniforms of T trials: sphere, dx, dy, dz (and the Metropolis draw at finite beta).
    delta : float
        Half-side of the trial cube, in d.
    beta : float
        1 / (m g d); inf for the hard-sphere limit.
    window : int64 array [steps, accepted]
        The current adaptation interval, carried across calls.
    adapt : Adaptation

    Returns
    -------
    (delta, accepted, overflow)
        The step size after the moves, moves accepted, and True if a cell ran out of slots
        (then the kernel stopped after the move that caused it).
    """
    count, members, slot, cell_of = cells
    n = pos.shape[0]
    lx = geom.lx
    lz = geom.lz
    finite_beta = beta < np.inf
    accepted = 0
    w_steps = window[0]
    w_acc = window[1]
    for t in range(rnd.shape[0]):
        i = int(rnd[t, 0] * n)
        dy = delta * (1.0 - 2.0 * rnd[t, 2])
        yn = pos[i, 1] + dy
        ok = yn >= 0.5
        if ok and dy > 0.0:
            if finite_beta:
                ok = rnd[t, 4] < math.exp(-beta * dy)
            else:
                ok = False
        if ok:
            xn = pos[i, 0] + delta * (1.0 - 2.0 * rnd[t, 1])
            if xn < 0.0:
                xn += lx
            elif xn >= lx:
                xn -= lx
            zn = pos[i, 2] + delta * (1.0 - 2.0 * rnd[t, 3])
            if zn < 0.0:
                zn += lz
            elif zn >= lz:
                zn -= lz
            if not unit_sphere_overlaps(i, xn, yn, zn, pos, geom, count, members):
                pos[i, 0] = xn
                pos[i, 1] = yn
                pos[i, 2] = zn
                accepted += 1
                w_acc += 1
                c = cell_of_point(xn, yn, zn, geom)
                if c != cell_of[i]:
                    cell_remove(i, count, members, slot, cell_of)
                    if not cell_insert(i, c, count, members, slot, cell_of):
                        window[0] = w_steps
                        window[1] = w_acc
                        return delta, accepted, True
        delta, w_steps, w_acc = _adapt_step(delta, w_steps, w_acc, adapt)
    window[0] = w_steps
    window[1] = w_acc
    return delta, accepted, False


@njit(cache=True, inline="always")
def _sphere_of_trial(s_hi, s_lo, jumps, k, ncol, n):
    """The sphere that trial k from the state (s_hi, s_lo) picks: its first uniform times n."""
    f_hi, f_lo = pcg64_advance(s_hi, s_lo, jumps, ncol * k + 1)
    return int(pcg64_uniform(f_hi, f_lo) * n)


@njit(cache=True)
def _rows_kernel(pos, start, deg, hd, ent, nbr, scale, lx, lz, rows, state, jumps, ncol, steps, delta, beta,
                 window, adapt, skin, margin, prefetch):
    """Up to `steps` trial moves on the neighbour rows.  Returns (done, delta, accepted,
    rereferenced); done < steps means the rows must be built afresh before trial `done`:
    either that trial found no room to re-reference its sphere or would reach above the
    rows' fixed-point range (it is not consumed), or the step size adapted after trial
    done - 1 has outgrown the skin (skin_outgrown).

    The arrays and numbers the trial loop reads (start ... nbr, scale, lx, lz) are the
    fields of `rows`, passed on their own: read through the NamedTuple inside this loop
    they made the reference tap measurably slower (docs/decisions/0015).  `rows` itself
    goes to `rereference`, off the hot path."""
    half_skin2 = 0.25 * skin * skin
    rereferenced = 0
    n = pos.shape[0]
    finite_beta = beta < np.inf
    # squared distances in units of 1 / scale^2, exact in int64: beyond the band they decide
    band = fixed_point_band(scale)
    lo_fixed = np.int64(math.floor((1.0 - band) * scale * scale))
    hi_fixed = np.int64(math.ceil((1.0 + band) * scale * scale))
    y_fixed_max = FIXED_LIMIT / scale
    s_hi = state[0]
    s_lo = state[1]
    accepted = 0
    done = 0
    w_steps = window[0]
    w_acc = window[1]
    # The spheres of the next trials are known from the state.  The row of trial t + A is
    # fetched during trial t (A = PREFETCH_AHEAD), from the start[] entry that was fetched
    # during trial t - A: on large beds start[] is out of cache too, and a prefetch whose
    # address is a miss stalls the loop as a load would.  coming[t mod A] holds the sphere
    # of trial t + A.
    coming = np.empty(PREFETCH_AHEAD, dtype=np.int64)
    if prefetch:
        for q in range(PREFETCH_AHEAD):
            coming[q] = _sphere_of_trial(s_hi, s_lo, jumps, PREFETCH_AHEAD + q, ncol, n)
    while done < steps:
        if prefetch:
            q = done & (PREFETCH_AHEAD - 1)
            prefetch_row(ent, start[coming[q]])
            coming[q] = _sphere_of_trial(s_hi, s_lo, jumps, 2 * PREFETCH_AHEAD, ncol, n)
            prefetch_item(start, coming[q])
        i = _sphere_of_trial(s_hi, s_lo, jumps, 0, ncol, n)
        c_hi, c_lo = pcg64_advance(s_hi, s_lo, jumps, 3)
        dy = delta * (1.0 - 2.0 * pcg64_uniform(c_hi, c_lo))
        b = start[i]
        h = 2 * b
        yn = hd[h + 1] + dy
        ok = yn >= 0.5
        if ok and dy > 0.0:
            if finite_beta:
                e_hi, e_lo = pcg64_advance(s_hi, s_lo, jumps, 5)
                ok = pcg64_uniform(e_hi, e_lo) < math.exp(-beta * dy)
            else:
                ok = False
        if ok:
            b_hi, b_lo = pcg64_advance(s_hi, s_lo, jumps, 2)
            d_hi, d_lo = pcg64_advance(s_hi, s_lo, jumps, 4)
            xu = hd[h] + delta * (1.0 - 2.0 * pcg64_uniform(b_hi, b_lo))
            zu = hd[h + 2] + delta * (1.0 - 2.0 * pcg64_uniform(d_hi, d_lo))
            if yn > y_fixed_max:
                break
            ex = xu - hd[h + 3]
            ey = yn - hd[h + 4]
            ez = zu - hd[h + 5]
            if ex * ex + ey * ey + ez * ez > half_skin2:
                if not rereference(i, pos, rows, skin):
                    break
                rereferenced += 1
            xn, wx = wrap_once(xu, lx)
            zn, wz = wrap_once(zu, lz)
            e_end = b + ROW_HEAD + deg[i]
            overlap = False
            if wx == 0.0 and wz == 0.0:
                tx = np.int64(to_fixed(xn, scale))
                ty = np.int64(to_fixed(yn, scale))
                tz = np.int64(to_fixed(zn, scale))
                for k in range(b + ROW_HEAD, e_end):
                    fx = ent[k, 0] - tx
                    fy = ent[k, 1] - ty
                    fz = ent[k, 2] - tz
                    d2 = fx * fx + fy * fy + fz * fz
                    if d2 < hi_fixed:
                        if d2 < lo_fixed:
                            overlap = True
                            break
                        # too close to contact for the fixed-point copy: the float64 image
                        j = nbr[k]
                        mk = ent[k, META]
                        dx = pos[j, 0] + meta_shift_x(mk, lx) - xn
                        ddy = pos[j, 1] - yn
                        dz = pos[j, 2] + meta_shift_z(mk, lz) - zn
                        if dx * dx + ddy * ddy + dz * dz < 1.0:
                            overlap = True
                            break
            else:
                # the trial crossed the periodic edge: images relative to the wrapped point,
                # with the arithmetic of the cell search
                for k in range(b + ROW_HEAD, e_end):
                    j = nbr[k]
                    sx = image_shift(pos[j, 0] - xn, lx)
                    sz = image_shift(pos[j, 2] - zn, lz)
                    dx = pos[j, 0] + sx - xn
                    ddy = pos[j, 1] - yn
                    dz = pos[j, 2] + sz - zn
                    if dx * dx + ddy * ddy + dz * dz < 1.0:
                        overlap = True
                        break
            if not overlap:
                accepted += 1
                w_acc += 1
                if wx != 0.0 or wz != 0.0:
                    # sphere i changed frame: its reference and the shifts of its pairs follow
                    hd[h + 3] += wx
                    hd[h + 5] += wz
                    for k in range(b + ROW_HEAD, e_end):
                        j = nbr[k]
                        mk = ent[k, META]
                        r = meta_rev(mk)
                        sx = meta_shift_x(mk, lx) + wx
                        sz = meta_shift_z(mk, lz) + wz
                        if abs(sx) > lx or abs(sz) > lz:
                            raise RuntimeError("MC neighbour rows: a pair's image moved two periods")
                        ent[k, META] = ent_meta(r, sx, sz)     # the partner's end: in the store below
                        ent[k, 0] = to_fixed(pos[j, 0] + sx, scale)
                        ent[k, 2] = to_fixed(pos[j, 2] + sz, scale)
                pos[i, 0] = xn
                pos[i, 1] = yn
                pos[i, 2] = zn
                hd[h] = xn
                hd[h + 1] = yn
                hd[h + 2] = zn
                y_fixed = to_fixed(yn, scale)
                for k in range(b + ROW_HEAD, e_end):
                    mk = ent[k, META]
                    # the partner's entry of this pair: this sphere's image in its frame, and its
                    # meta (rev = k, the shift codes negated; new ones only if i changed frame)
                    store_entry(ent, meta_rev(mk), to_fixed(xn - meta_shift_x(mk, lx), scale), y_fixed,
                                to_fixed(zn - meta_shift_z(mk, lz), scale), np.int32(reverse_meta(mk, k)))
        adapted, w_steps, w_acc = _adapt_step(delta, w_steps, w_acc, adapt)
        s_hi, s_lo = pcg64_advance(s_hi, s_lo, jumps, ncol)
        done += 1
        if adapted != delta:
            delta = adapted
            if skin_outgrown(skin, margin, delta):
                break
    state[0] = s_hi
    state[1] = s_lo
    window[0] = w_steps
    window[1] = w_acc
    return done, delta, accepted, rereferenced


def mc_steps_rows(pos, rows, state, jumps, ncol, steps, delta, beta, window, adapt, skin, margin, prefetch=True):
    """`steps` trial moves on the neighbour rows, with the rule, decisions and random
    numbers of `mc_steps`.

    Parameters
    ----------
    pos : (N, 3) float64 array
        Centres in d, laterally wrapped; updated in place.
    rows : Rows
        From build_neighbour_rows with list radius 1 + skin.
    state : uint64 array
        PCG64 state (pcg64_load), advanced in place by `ncol` uniforms per trial.
    jumps : uint64 array
        From row_jumps.
    ncol : int
        Uniforms per trial.
    steps : int
        Trial moves to make.
    delta, beta, window, adapt
        As for mc_steps.
    skin : float
        The rows' skin in d; needs 2 sqrt(3) delta <= skin - margin.
    margin : float
        The skin's part beyond the reach of the trials, in d.
    prefetch : bool
        Ask the CPU for the rows of coming trials ahead of time (no effect on results).

    Returns
    -------
    RowMoves
        The rows are built afresh if a row runs out of room, and whenever delta has shrunk
        so far that the skin `margin + 2 sqrt(3) delta` would be under 3/4 of the present
        one (skin_outgrown), at the start or between two trials: builds counts those, and
        the rows and skin returned are the present ones.
    """
    accepted = 0
    builds = 0
    rereferenced = 0
    left = steps
    lx, lz = rows.grid.lx, rows.grid.lz
    prefetch = prefetch and jumps.shape[0] > ncol * 2 * PREFETCH_AHEAD + 1
    if skin_outgrown(skin, margin, delta):
        skin = skin_for(margin, delta)
        rows = build_neighbour_rows(pos, lx, lz, skin)
        builds += 1
    while True:
        done, delta, acc, rr = _rows_kernel(pos, rows.start, rows.deg, rows.hd, rows.ent, rows.nbr, rows.scale,
                                            lx, lz, rows, state, jumps, ncol, left, delta, beta, window, adapt,
                                            skin, margin, prefetch)
        accepted += acc
        rereferenced += rr
        left -= done
        if left == 0:
            break
        skin = skin_for(margin, delta)
        rows = build_neighbour_rows(pos, lx, lz, skin)
        builds += 1
    return RowMoves(delta, accepted, builds, rereferenced, skin, rows)
