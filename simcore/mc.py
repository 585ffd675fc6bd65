"""Hard-sphere Monte Carlo tapping (SPEC "Model 1"), in units of d, m g d.

A trial move picks a sphere at random and displaces it uniformly in a cube of
half-side delta; it is rejected if the sphere would cross the floor
(y' < 1/2) or overlap another sphere (centre distance < 1).  An uphill move
(dy > 0) is then accepted with probability exp(-beta dy); at beta = inf it is
rejected outright and no exponential is evaluated.  Cheap rejections come
first: floor, then energy, and only then the neighbour search.

The step size shrinks by `adapt_factor` at the end of every `adapt_interval`
steps in which fewer than `adapt_acceptance` of the moves were accepted; it
never grows and never falls below `delta_min`.  It restarts from `delta0` at
each settle.  A settle ends when the monitored solids fraction changed by less
than `tolerance` on `consecutive` successive checks, `check_interval` steps
apart, or when `max_steps` is reached (flagged).

Random numbers: 4 uniforms per trial at beta = inf, 5 at finite beta, in the
order of numpy's `Generator.random` on the settle's PCG64 stream.  While delta
> ROW_DELTA_MAX (the start of a pour) they are drawn by numpy in chunks and the
overlap test searches the 27 cells around the trial position (`mc_steps`);
after that (every tap settle) the kernel draws the same numbers itself and tests
against neighbour rows (`mc_steps_rows`, see simcore/cells.py).  Both make the
same decisions, so a settle's result does not depend on which ran when.

Why one file of about 550 lines: both kernels, the settle that switches between
them, the taps and the simulation object are one model; the neighbour-search data
structures they use live in simcore/cells.py.
"""
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .box import image_shift, wrap_lateral, wrap_once
from .cells import (make_geometry, cells_for, cell_of_point, cell_insert, cell_remove, find_pairs,
                    unit_sphere_overlaps, build_neighbour_rows, neighbour_rows_fit, rereference, prefetch_row,
                    prefetch_item, fixed_point_band, to_fixed, ent_meta, meta_rev, meta_shift_x, meta_shift_z,
                    ROW_HEAD, ROW_SCALE, FIXED_LIMIT, reverse_meta, store_entry)
from .rng import is_pcg64, pcg64_load, pcg64_store, pcg64_jumps, pcg64_advance, pcg64_uniform
from .packings import random_placement, fcc_crystal
from .observables import ObservationParams, free_surface_height, slab_solid_volume, SPHERE_VOLUME, MIN_REGION

CHUNK = 16384          # trial moves per call of the kernel
CELL_CAPACITY = 16     # hard unit spheres: at most 8 centres fit a cell of side < 2/sqrt(3)
ROW_DELTA_MAX = 0.1    # neighbour rows once delta <= this (every tap settle from delta0 = 0.1)
ROW_MARGIN = 0.2       # skin of the rows = ROW_MARGIN + 2 sqrt(3) delta at their build
PREFETCH_AHEAD = 8     # trials: the row of trial t + PREFETCH_AHEAD is fetched during trial t,
                       # its start[] entry during trial t - PREFETCH_AHEAD (a power of 2)
assert PREFETCH_AHEAD & (PREFETCH_AHEAD - 1) == 0
ROW_PREFETCH = True


@njit(cache=True, inline="always")
def skin_for(margin, delta):
    """The skin of rows built at step size delta: a sphere may drift margin / 2 from its
    reference before its trial positions (up to sqrt(3) delta further) leave the skin."""
    return margin + 2.0 * math.sqrt(3.0) * delta


def row_skin(delta):
    """skin_for the settle's margin, ROW_MARGIN."""
    return skin_for(ROW_MARGIN, delta)


def row_jumps(words, ncol):
    """The jumps the rows kernel takes from the PCG64 state `words` (pcg64_load), with
    `ncol` uniforms per trial: up to the first uniform of trial 2 PREFETCH_AHEAD."""
    return pcg64_jumps(words, ncol * (2 * PREFETCH_AHEAD + 1))


@njit(cache=True, inline="always")
def skin_outgrown(skin, margin, delta):
    """True once delta has shrunk the skin the rows need (margin + 2 sqrt(3) delta) below
    3/4 of the skin they were built with: rows that wide list partners no trial can reach
    (~15 instead of ~9 per sphere at delta = 0.001 after a build at 0.1), which every trial
    reads and every accepted move writes, so they are built afresh."""
    return skin_for(margin, delta) < 0.75 * skin


@dataclass(frozen=True)
class SettleParams:
    beta: float = math.inf        # 1 / (m g d)
    delta0: float = 0.1           # initial half-side of the trial cube, in d
    delta_min: float = 1e-3
    adapt_interval: int = 10_000
    adapt_factor: float = 0.995
    adapt_acceptance: float = 0.5
    check_interval: int = 1_000_000
    tolerance: float = 1e-3
    consecutive: int = 2
    max_steps: int = 200_000_000
    monitor: str = "nu_and_height"   # or "nu": the literal reference rule
    height_tolerance: float = 1e-3    # in d, per check (monitor "nu_and_height")

    def __post_init__(self):
        problems = []
        if not self.beta > 0:
            problems.append(f"beta must be > 0 (inf for the reference), got {self.beta}")
        if not self.delta0 > 0:
            problems.append(f"delta0 must be > 0, got {self.delta0}")
        if not 0 < self.delta_min <= self.delta0:
            problems.append(f"delta_min must be in (0, delta0 = {self.delta0}], got {self.delta_min}")
        if not 0 < self.adapt_factor <= 1:
            problems.append(f"adapt_factor must be in (0, 1], got {self.adapt_factor}")
        if self.adapt_interval < 1 or self.check_interval < 1 or self.max_steps < 1 or self.consecutive < 1:
            problems.append("adapt_interval, check_interval, max_steps and consecutive must be >= 1")
        if not self.tolerance > 0 or not self.height_tolerance > 0:
            problems.append("tolerance and height_tolerance must be > 0")
        if self.monitor not in ("nu", "nu_and_height"):
            problems.append(f"monitor must be 'nu' or 'nu_and_height', got {self.monitor!r}")
        if problems:
            raise ValueError("; ".join(problems))


@dataclass
class SettleResult:
    steps: int = 0
    accepted: int = 0
    delta: float = 0.0
    budget_hit: bool = False
    checks: int = 0
    rebuilds: int = 0             # builds of the neighbour rows after the first
    rereferenced: int = 0         # spheres whose rows were remade (they drifted skin/2)
    monitor: float = math.nan     # the solids fraction at the last check
    history: list = field(default_factory=list)  # (steps, monitor, mean height, delta) per check

    @property
    def acceptance(self):
        return self.accepted / self.steps if self.steps else math.nan


@njit(cache=True, inline="always")
def _adapt_step(delta, w_steps, w_accepted, adapt_interval, adapt_acceptance, adapt_factor, delta_min):
    """The step-size rule (SPEC), after one more step: (w_steps, w_accepted) are the steps
    before it and the moves accepted (this one included) of the current interval; at its
    end, delta shrinks by adapt_factor (not below delta_min) when fewer than
    adapt_acceptance of its steps were accepted.  Returns (delta, w_steps, w_accepted).
    The kernels keep the counts in locals and store them to `window` once per call: a
    store per trial into the array, behind an accepted move's partner writes that miss
    the cache, held up the MC rows kernel (55 296 spheres: 1.12x the rate without it)."""
    w_steps += 1
    if w_steps == adapt_interval:
        if w_accepted < adapt_acceptance * adapt_interval:
            delta = max(delta * adapt_factor, delta_min)
        w_steps = 0
        w_accepted = 0
    return delta, w_steps, w_accepted


@njit(cache=True)
def mc_steps(pos, geom, count, members, slot, cell_of, rnd, delta, beta, window,
             adapt_interval, adapt_factor, adapt_acceptance, delta_min):
    """Run one trial move per row of `rnd`.  Returns (delta, accepted, overflow).

    `window` = [steps, accepted] of the current adaptation window, carried
    across calls.  `overflow` is True if a cell ran out of slots (then the
    move that caused it is undone and the kernel stops)."""
    n = pos.shape[0]
    lx = geom[7]
    lz = geom[8]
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
        delta, w_steps, w_acc = _adapt_step(delta, w_steps, w_acc, adapt_interval, adapt_acceptance, adapt_factor,
                                            delta_min)
    window[0] = w_steps
    window[1] = w_acc
    return delta, accepted, False


@njit(cache=True, inline="always")
def _sphere_of_trial(s_hi, s_lo, jumps, k, ncol, n):
    """The sphere that trial k from the state (s_hi, s_lo) picks: its first uniform times n."""
    f_hi, f_lo = pcg64_advance(s_hi, s_lo, jumps, ncol * k + 1)
    return int(pcg64_uniform(f_hi, f_lo) * n)


@njit(cache=True)
def _rows_kernel(pos, start, deg, hd, ent, meta, nbr, grid, count, members, slot, cell_of, state, jumps,
                 ncol, steps, delta, beta, window, adapt_interval, adapt_factor, adapt_acceptance, delta_min,
                 lx, lz, skin, margin, prefetch):
    """Up to `steps` trial moves on the neighbour rows.  Returns (done, delta, accepted,
    rereferenced); done < steps means the rows must be built afresh before trial `done`:
    either that trial found no room to re-reference its sphere or would reach above the
    rows' fixed-point range (it is not consumed), or the step size adapted after trial
    done - 1 has outgrown the skin (skin_outgrown)."""
    half_skin2 = 0.25 * skin * skin
    rereferenced = 0
    n = pos.shape[0]
    finite_beta = beta < np.inf
    # squared distances in units of 1 / scale^2, exact in int64: beyond the band they decide
    scale = grid[ROW_SCALE]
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
                if not rereference(i, pos, start, deg, hd, ent, meta, nbr, grid, count, members, slot,
                                   cell_of, skin):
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
                        mk = meta[k, 3]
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
                        mk = meta[k, 3]
                        r = meta_rev(mk)
                        sx = meta_shift_x(mk, lx) + wx
                        sz = meta_shift_z(mk, lz) + wz
                        if abs(sx) > lx or abs(sz) > lz:
                            raise RuntimeError("MC neighbour rows: a pair's image moved two periods")
                        meta[k, 3] = ent_meta(r, sx, sz)     # the partner's end: in the store below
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
                    mk = meta[k, 3]
                    # the partner's entry of this pair: this sphere's image in its frame, and its
                    # meta (rev = k, the shift codes negated; new ones only if i changed frame)
                    store_entry(ent, meta_rev(mk), to_fixed(xn - meta_shift_x(mk, lx), scale), y_fixed,
                                to_fixed(zn - meta_shift_z(mk, lz), scale), np.int32(reverse_meta(mk, k)))
        adapted, w_steps, w_acc = _adapt_step(delta, w_steps, w_acc, adapt_interval, adapt_acceptance, adapt_factor,
                                              delta_min)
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


def mc_steps_rows(pos, rows, state, jumps, ncol, steps, delta, beta, window,
                  adapt_interval, adapt_factor, adapt_acceptance, delta_min, lx, lz, skin, margin,
                  prefetch=True):
    """`steps` trial moves with the rule, decisions and random numbers of `mc_steps`,
    the uniforms drawn from the PCG64 state `state` (advanced in place, `ncol` per trial),
    overlaps tested against the neighbour rows `rows` (from build_neighbour_rows, with
    list radius 1 + skin).  Needs 2 sqrt(3) delta <= skin - margin.  The rows are built
    afresh if a row runs out of room, and whenever delta has shrunk so far that the skin
    `margin + 2 sqrt(3) delta` would be under 3/4 of the present one (skin_outgrown), at
    the start or between two trials.

    Returns (delta, accepted, builds, rereferenced, skin, rows)."""
    accepted = 0
    builds = 0
    rereferenced = 0
    left = steps
    prefetch = prefetch and jumps.shape[0] > ncol * 2 * PREFETCH_AHEAD + 1
    if skin_outgrown(skin, margin, delta):
        skin = skin_for(margin, delta)
        rows = build_neighbour_rows(pos, lx, lz, skin)
        builds += 1
    while True:
        start, deg, hd, ent, meta, nbr, grid, count, members, slot, cell_of = rows
        done, delta, acc, rr = _rows_kernel(pos, start, deg, hd, ent, meta, nbr, grid, count, members,
                                            slot, cell_of, state, jumps, ncol, left, delta, beta, window,
                                            adapt_interval, adapt_factor, adapt_acceptance, delta_min,
                                            lx, lz, skin, margin, prefetch)
        accepted += acc
        rereferenced += rr
        left -= done
        if left == 0:
            break
        skin = skin_for(margin, delta)
        rows = build_neighbour_rows(pos, lx, lz, skin)
        builds += 1
    return delta, accepted, builds, rereferenced, skin, rows


def settle_monitor(pos, obs: ObservationParams):
    """The solids fraction a settle watches: bulk nu over [y_lo, h - margin], or the
    global nu where the bed is too thin for that region (tiny test beds)."""
    h = free_surface_height(pos, obs.lx, obs.lz, 0.0)
    y_hi = h - obs.margin
    if y_hi - obs.y_lo >= MIN_REGION:
        y = np.ascontiguousarray(pos[:, 1])
        return slab_solid_volume(y, obs.y_lo, y_hi) / (obs.lx * obs.lz * (y_hi - obs.y_lo))
    return pos.shape[0] * SPHERE_VOLUME / (obs.lx * obs.lz * h)


def settle(pos, params: SettleParams, obs: ObservationParams, rng: np.random.Generator) -> SettleResult:
    """Gravity-driven Metropolis settle of the hard spheres `pos` (modified in place)."""
    n = pos.shape[0]
    res = SettleResult(delta=params.delta0)
    if n == 0:
        return res
    lx, lz = obs.lx, obs.lz
    wrap_lateral(pos, lx, lz)
    ncol = 4 if math.isinf(params.beta) else 5
    # Two kernels with the same decisions and the same random numbers: the cell search
    # with uniforms drawn by numpy in chunks while moves are long (the pour), the
    # neighbour rows with the PCG64 stream drawn inside the kernel once
    # delta <= ROW_DELTA_MAX (every tap settle from delta0 = 0.1).  delta never grows
    # in a settle, so it switches at most once.
    rows_ok = is_pcg64(rng) and neighbour_rows_fit(lx, lz, row_skin(ROW_DELTA_MAX))
    cells = rows = None
    window = np.zeros(2, dtype=np.int64)
    delta = params.delta0
    previous = settle_monitor(pos, obs)
    previous_height = float(pos[:, 1].mean())
    watch_height = params.monitor == "nu_and_height"
    agreeing = 0
    while True:
        todo = min(params.check_interval, params.max_steps - res.steps)
        while todo > 0:
            if rows_ok and delta <= ROW_DELTA_MAX:
                if rows is None:
                    skin = row_skin(delta)
                    rows = build_neighbour_rows(pos, lx, lz, skin)
                    words = pcg64_load(rng)
                    jumps = row_jumps(words, ncol)
                delta, acc, nbuild, nref, skin, rows = mc_steps_rows(
                    pos, rows, words, jumps, ncol, todo, delta, params.beta, window, params.adapt_interval,
                    params.adapt_factor, params.adapt_acceptance, params.delta_min, lx, lz, skin, ROW_MARGIN,
                    ROW_PREFETCH)
                pcg64_store(rng, words)
                res.rebuilds += nbuild
                res.rereferenced += nref
                m = todo
            else:
                if cells is None:
                    geom = make_geometry(lx, lz, 0.0, float(pos[:, 1].max()) + 1.0, 1.0)
                    cells = cells_for(pos, geom, CELL_CAPACITY)
                m = min(CHUNK, todo)
                rnd = rng.random((m, ncol))
                delta, acc, overflow = mc_steps(pos, geom, *cells, rnd, delta,
                                                params.beta, window, params.adapt_interval,
                                                params.adapt_factor, params.adapt_acceptance,
                                                params.delta_min)
                if overflow:
                    raise RuntimeError(f"cell capacity {CELL_CAPACITY} exceeded during the settle: "
                                       "the configuration has overlapping spheres")
            res.accepted += acc
            res.steps += m
            todo -= m
        current = settle_monitor(pos, obs)
        height = float(pos[:, 1].mean())
        res.checks += 1
        res.history.append((res.steps, current, height, delta))
        still = abs(current - previous) < params.tolerance
        if watch_height:
            still = still and abs(height - previous_height) < params.height_tolerance
        agreeing = agreeing + 1 if still else 0
        previous, previous_height = current, height
        if agreeing >= params.consecutive:
            break
        if res.steps >= params.max_steps:
            res.budget_hit = True
            break
    res.delta = delta
    res.monitor = previous
    return res


def tap_lift(pos, gamma):
    """Raise the whole assembly by gamma (in d) off the floor."""
    pos[:, 1] += gamma


def tap_dilation(pos, lam):
    """Stretch heights about the floor contact plane y = 1/2: (y - 1/2) -> lam (y - 1/2)."""
    pos[:, 1] = 0.5 + lam * (pos[:, 1] - 0.5)


def lift_energy(y_before, y_after):
    """Potential-energy increase per sphere of a tap, Delta U / (N m g d) = <y' - y>, from
    the heights (in d) before and after it: gamma for a lift by gamma (to rounding),
    (lam - 1) <y - 1/2> for a dilation, which shrinks as the bed compacts."""
    return float(np.mean(np.asarray(y_after) - np.asarray(y_before)))


def dilation_matching_lift(pos, gamma):
    """The lam whose dilation raises the potential energy as much as a lift by gamma.

    A lift raises every sphere by gamma; a dilation raises sphere i by
    (lam - 1)(y_i - 1/2).  Equal mean rise gives lam = 1 + gamma / <y - 1/2>, exactly."""
    mean_height = float(np.mean(pos[:, 1] - 0.5))
    if mean_height <= 0.0:
        raise ValueError("every sphere rests on the floor: no dilation can match a lift")
    return 1.0 + gamma / mean_height


def overlap_report(pos, lx, lz):
    """(smallest centre distance among pairs closer than 1.5 d, lowest centre height)."""
    i, j = find_pairs(pos, lx, lz, 1.5)
    dmin = math.inf
    if i.size:
        d = pos[j] - pos[i]
        d[:, 0] -= lx * np.rint(d[:, 0] / lx)
        d[:, 2] -= lz * np.rint(d[:, 2] / lz)
        dmin = float(np.sqrt((d * d).sum(axis=1)).min())
    return dmin, float(pos[:, 1].min())


@dataclass(frozen=True)
class TapParams:
    mode: str = "lift"               # "lift" or "dilation"
    gamma: float | None = None       # lift height, in d
    lam: float | None = None         # dilation factor
    match_gamma: float | None = None  # dilation: lam matched to a lift by this gamma on the initial bed


@dataclass(frozen=True)
class InitialParams:
    state: str = "poured"            # "poured", "crystal" or "file" (positions given)
    fill_fraction: float = 0.3       # pour: solids fraction of the random placement
    pour_delta0: float = 0.5         # pour: initial step size of its settle
    settle: bool = False             # settle a crystal or a loaded state before tap 1
    positions: np.ndarray | None = None


class MCSimulation:
    """One MC realization: its bed and the tap-and-settle protocol (SPEC "Model 1").

    Holds positions only: an MC scene allocates no velocities."""
    model = "mc"
    diagnostics = {
        "mc_steps": ("1", "trial moves in the settle"),
        "mc_acceptance": ("1", "fraction of trial moves accepted in the settle"),
        "mc_delta": ("d", "step size at the end of the settle"),
        "mc_checks": ("1", "convergence checks made in the settle"),
        "mc_budget_hit": ("1", "1 if the settle stopped at its step budget, unconverged"),
        "mc_lambda": ("1", "dilation factor applied by the tap"),
        "mc_lift_energy": ("1", "potential-energy increase per sphere by the tap's lift or dilation, "
                                "Delta U / (N m g d) = <y after - y before> (a lift by gamma d: gamma)"),
    }

    def __init__(self, n, obs: ObservationParams, settle: SettleParams, tap: TapParams, initial: InitialParams):
        self.n = n
        self.obs = obs
        self.settle_params = settle
        self.tap_params = tap
        self.initial = initial
        self.pos = None
        self.lam = tap.lam if tap.mode == "dilation" else None

    def _settle(self, rng, delta0=None):
        params = self.settle_params
        if delta0 is not None:
            params = SettleParams(**{**params.__dict__, "delta0": delta0,
                                     "delta_min": min(params.delta_min, delta0)})
        res = settle(self.pos, params, self.obs, rng)
        return self._diag(res)

    @staticmethod
    def _diag(res: SettleResult, lam=math.nan):
        return {"mc_steps": res.steps, "mc_acceptance": res.acceptance, "mc_delta": res.delta,
                "mc_checks": res.checks, "mc_budget_hit": int(res.budget_hit), "mc_lambda": lam,
                "mc_lift_energy": math.nan}

    def prepare(self, rng):
        ini = self.initial
        lx, lz = self.obs.lx, self.obs.lz
        diag = self._diag(SettleResult(delta=math.nan))
        if ini.state == "poured":
            self.pos = random_placement(self.n, lx, lz, rng, ini.fill_fraction)
            diag = self._settle(rng, delta0=ini.pour_delta0)
        else:
            if ini.state == "crystal":
                layers = self.n // (int(lx) * int(lz))
                self.pos = fcc_crystal(int(lx), int(lz), layers)
            else:
                self.pos = np.array(ini.positions, dtype=np.float64, copy=True)
                wrap_lateral(self.pos, lx, lz)
                dmin, ymin = overlap_report(self.pos, lx, lz)
                if dmin < 1.0 - 1e-9 or ymin < 0.5 - 1e-9:
                    raise ValueError(f"the loaded state has overlapping spheres (closest centres {dmin:.6f} d, "
                                     f"lowest centre {ymin:.6f} d); hard spheres need >= 1 and >= 0.5")
            if ini.settle:
                diag = self._settle(rng)
        if self.tap_params.mode == "dilation" and self.lam is None:
            self.lam = dilation_matching_lift(self.pos, self.tap_params.match_gamma)
        return diag

    def tap(self, k, rng):
        before = self.pos[:, 1].copy()
        if self.tap_params.mode == "lift":
            tap_lift(self.pos, self.tap_params.gamma)
            lam = math.nan
        else:
            tap_dilation(self.pos, self.lam)
            lam = self.lam
        energy = lift_energy(before, self.pos[:, 1])
        diag = self._settle(rng)
        diag["mc_lambda"] = lam
        diag["mc_lift_energy"] = energy
        return diag

    def positions_in_d(self):
        return self.pos

    def floor_height_in_d(self):
        return 0.0

    def checkpoint(self):
        ck = {"position": self.pos.copy()}
        if self.lam is not None:
            ck["mc_lambda"] = np.array(self.lam)
        return ck

    def restore(self, ck):
        self.pos = np.array(ck["position"], dtype=np.float64, copy=True)
        if "mc_lambda" in ck:
            self.lam = float(ck["mc_lambda"])

