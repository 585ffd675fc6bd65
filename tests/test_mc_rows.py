"""The fast MC path changes no physics: the in-kernel PCG64 stream is numpy's, the
neighbour rows never miss a neighbour, and a settle on the rows makes bit for bit the
moves of the cell search with numpy's chunked uniforms."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from simcore import mc
from simcore.grid import find_pairs
from simcore.rows import (build_neighbour_rows, ROW_HEAD, REV_SHIFT, META, FIXED_LIMIT, ent_meta, reverse_meta,
                          meta_rev, meta_shift_x, meta_shift_z, fixed_point_scale)
from simcore.mc import SettleParams, settle, tap_lift, tap_dilation, mc_steps_rows, row_skin
from simcore.mc_moves import Adaptation
from simcore.observables import ObservationParams
from simcore.packings import random_placement
from simcore.rng import stage_rng, pcg64_load, pcg64_store, pcg64_jumps, pcg64_fill

OBS6 = ObservationParams(6.0, 6.0)


@pytest.fixture(scope="module")
def bed():
    pos = random_placement(288, 6.0, 6.0, stage_rng(5, 0), 0.3)
    settle(pos, SettleParams(delta0=0.5, check_interval=83_333, max_steps=20_000_000), OBS6, stage_rng(5, 0))
    return pos


def test_the_kernel_stream_is_numpys_generator_random():
    rng, twin = stage_rng(3, 7), stage_rng(3, 7)
    rng.random(5)
    twin.random(5)
    words = pcg64_load(rng)
    out = np.empty(10_001)
    pcg64_fill(words, pcg64_jumps(words, 5), out)
    pcg64_store(rng, words)
    assert np.array_equal(out, twin.random(10_001))
    assert np.array_equal(rng.random(7), twin.random(7))      # the Generator carries on where numpy would


def test_a_jump_of_k_steps_is_k_single_steps():
    words = pcg64_load(stage_rng(1, 2))
    jumps = pcg64_jumps(words, 5)
    for k in range(6):
        stepped = words.copy()
        pcg64_fill(stepped, jumps, np.empty(k))
        assert np.array_equal(stepped[:2], pcg64_advance_py(words, jumps, k))


def pcg64_advance_py(words, jumps, m):
    a = (int(jumps[m, 0]) << 64) | int(jumps[m, 1])
    c = (int(jumps[m, 2]) << 64) | int(jumps[m, 3])
    s = (int(words[0]) << 64) | int(words[1])
    s = (a * s + c) % (1 << 128)
    return np.array([s >> 64, s & ((1 << 64) - 1)], dtype=np.uint64)


def _row_pairs(start, deg, nbr):
    pairs = set()
    for i in range(start.size - 1):
        for e in range(start[i] + ROW_HEAD, start[i] + ROW_HEAD + deg[i]):
            pairs.add((i, int(nbr[e])))
    return pairs


def _row_view(rows, lx=6.0, lz=6.0):
    """The rows as arrays: positions and references per sphere (float64); per entry the
    image (its fixed-point copy), the shifts (decoded) and the back reference."""
    start, deg, hd, ent = rows.start, rows.deg, rows.hd, rows.ent
    n = start.size - 1
    own = np.array([hd[2 * start[a]:2 * start[a] + 3] for a in range(n)])
    ref = np.array([hd[2 * start[a] + 3:2 * start[a] + 6] for a in range(n)])
    m = ent[:, META].astype(np.int64)
    shx = (((m >> 2) & 3) - 1) * lx
    shz = ((m & 3) - 1) * lz
    return own, ref, ent[:, :3], shx, shz, m >> REV_SHIFT


def _check_rows(pos, rows, skin, lx=6.0, lz=6.0):
    """The invariant of the rows: listed both ways with consistent images and back
    references, every pair whose references are within 1 + skin listed, every sphere
    within skin/2 of its reference."""
    start, deg, nbr, scale = rows.start, rows.deg, rows.nbr, rows.scale
    own, ref, img, shx, shz, rev = _row_view(rows, lx, lz)
    n = pos.shape[0]
    assert math.frexp(scale)[0] == 0.5                    # a power of two
    assert np.array_equal(own, pos)
    assert np.all(((own - ref) ** 2).sum(axis=1) <= 0.25 * skin ** 2)
    ref[:, 0] %= lx
    ref[:, 2] %= lz
    i, j = find_pairs(ref, lx, lz, 1.0 + skin)
    needed = set(zip(i.tolist(), j.tolist())) | set(zip(j.tolist(), i.tolist()))
    listed = _row_pairs(start, deg, nbr)
    assert needed <= listed
    for a in range(n):
        b = start[a]
        for e in range(b + ROW_HEAD, b + ROW_HEAD + deg[a]):
            k = nbr[e]
            exact = pos[k] + [shx[e], 0.0, shz[e]]
            assert np.array_equal(img[e], np.rint(exact * scale))     # the fixed-point copy of the image
            assert np.all(np.abs(img[e]) <= FIXED_LIMIT)
            assert shx[e] in (-lx, 0.0, lx) and shz[e] in (-lz, 0.0, lz)
            assert nbr[rev[e]] == a and rev[rev[e]] == e and shx[rev[e]] == -shx[e] and shz[rev[e]] == -shz[e]
            assert ((exact - pos[a]) ** 2).sum() < (1.0 + 2.0 * skin) ** 2     # the nearest image
    return listed


def test_fresh_rows_hold_exactly_the_pairs_within_the_list_radius_nearest_first(bed):
    skin = row_skin(0.05)
    rows = build_neighbour_rows(bed, 6.0, 6.0, skin)
    listed = _check_rows(bed, rows, skin)
    i, j = find_pairs(bed, 6.0, 6.0, 1.0 + skin)
    assert listed == set(zip(i.tolist(), j.tolist())) | set(zip(j.tolist(), i.tolist()))
    start, deg, nbr = rows.start, rows.deg, rows.nbr
    _, _, _, shx, shz, _ = _row_view(rows)
    for a in range(bed.shape[0]):
        e = np.arange(start[a] + ROW_HEAD, start[a] + ROW_HEAD + deg[a])
        image = bed[nbr[e]] + np.stack([shx[e], np.zeros(e.size), shz[e]], axis=1)
        d2 = ((image - bed[a]) ** 2).sum(axis=1)
        assert np.all(np.diff(d2) >= 0)


def test_rows_keep_their_invariant_while_spheres_are_re_referenced(bed):
    """A lifted bed falls for a while: many spheres drift out of their skin and are
    re-referenced one by one; the rows stay complete and consistent."""
    pos = bed.copy()
    tap_lift(pos, 0.4)
    delta = 0.1
    skin = row_skin(delta)
    rows = build_neighbour_rows(pos, 6.0, 6.0, skin)
    rng = stage_rng(12, 1)
    words = pcg64_load(rng)
    jumps = mc.row_jumps(words, 4)
    window = np.zeros(2, dtype=np.int64)
    rereferenced = 0
    for _ in range(5):
        delta, acc, builds, nref, skin, rows = mc_steps_rows(pos, rows, words, jumps, 4, 200_000, delta, math.inf,
                                                             window, Adaptation(10**9, 1.0, 0.5, 1e-3), skin,
                                                             mc.ROW_MARGIN)
        rereferenced += nref
        _check_rows(pos, rows, skin)
    assert rereferenced > 100


def test_rows_are_rebuilt_as_soon_as_the_step_size_has_outgrown_their_skin(bed):
    """One long call in which delta adapts down from 0.1: the rows follow it inside the
    call (not only at its start), so they never stay more than 4/3 as wide as the step
    size needs, and they stay complete."""
    pos = bed.copy()
    tap_lift(pos, 0.25)
    delta = 0.1
    skin = row_skin(delta)
    rows = build_neighbour_rows(pos, 6.0, 6.0, skin)
    words = pcg64_load(stage_rng(13, 1))
    jumps = mc.row_jumps(words, 4)
    window = np.zeros(2, dtype=np.int64)
    delta, acc, builds, nref, skin, rows = mc_steps_rows(pos, rows, words, jumps, 4, 600_000, delta, math.inf,
                                                         window, Adaptation(1000, 0.99, 0.5, 1e-3), skin,
                                                         mc.ROW_MARGIN)
    assert delta < 0.05 and builds >= 2
    assert not (mc.ROW_MARGIN + 2 * math.sqrt(3) * delta < 0.75 * skin)
    assert skin < 0.75 * row_skin(0.1)
    _check_rows(pos, rows, skin)


def _brute_force_overlaps(pos, i, x, y, z, lx, lz):
    d = pos - [x, y, z]
    d[:, 0] -= lx * np.rint(d[:, 0] / lx)
    d[:, 2] -= lz * np.rint(d[:, 2] / lz)
    r2 = (d * d).sum(axis=1)
    r2[i] = np.inf
    return bool((r2 < 1.0).any())


@pytest.mark.parametrize("delta", [0.1, 0.02])
def test_every_row_decision_is_the_brute_force_overlap_decision(bed, delta):
    """One trial per call, each checked against all spheres; the bed is lifted so that
    moves are accepted, rows get rebuilt and spheres cross the periodic edges."""
    pos = bed.copy()
    tap_lift(pos, 0.3)
    skin = row_skin(delta)
    rows = build_neighbour_rows(pos, 6.0, 6.0, skin)
    rng = stage_rng(11, 1)
    rereferenced = 0
    words = pcg64_load(rng)
    jumps = mc.row_jumps(words, 4)
    window = np.zeros(2, dtype=np.int64)
    accepted = rejected_overlap = rebuilds = crossings = 0
    for _ in range(15000):
        u = np.empty(4)
        pcg64_fill(words.copy(), jumps, u)              # the trial's uniforms, without consuming them
        i = int(u[0] * pos.shape[0])
        x = (pos[i, 0] + delta * (1 - 2 * u[1])) % 6.0
        y = pos[i, 1] + delta * (1 - 2 * u[2])
        z = (pos[i, 2] + delta * (1 - 2 * u[3])) % 6.0
        before = pos[i].copy()
        _, _, builds, nref, skin, rows = mc_steps_rows(pos, rows, words, jumps, 4, 1, delta, math.inf, window,
                                                       Adaptation(10**9, 1.0, 0.5, 1e-3), skin, mc.ROW_MARGIN)
        rebuilds += builds
        rereferenced += nref
        moved = not np.array_equal(pos[i], before)
        crossings += moved and (abs(pos[i, 0] - before[0]) > 3 or abs(pos[i, 2] - before[2]) > 3)
        if y > before[1] or y < 0.5:
            assert not moved
            continue
        overlap = _brute_force_overlaps(pos, i, x, y, z, 6.0, 6.0)   # sphere i itself is left out
        assert moved == (not overlap)
        accepted += moved
        rejected_overlap += overlap
    assert accepted > 100 and rejected_overlap > 100 and rereferenced > 0 and crossings > 0


def _first_trial(seed, delta):
    """The first trial's sphere index (of two) and displacement on stream `seed`, for a
    seed whose first trial moves down (so that at beta = inf only the overlap decides)."""
    while True:
        words = pcg64_load(stage_rng(seed, 1))
        u = np.empty(4)
        pcg64_fill(words.copy(), pcg64_jumps(words, 4), u)
        if u[2] > 0.5:
            return seed, int(u[0] * 2), delta * (1 - 2 * u[1:])
        seed += 1


def _run_first_trial(pos, seed, delta, length):
    """Fresh rows of `pos` and the first trial of stream `seed` on them (beta = inf);
    returns the rows."""
    skin = row_skin(delta)
    rows = build_neighbour_rows(pos, length, length, skin)
    words = pcg64_load(stage_rng(seed, 1))
    mc_steps_rows(pos, rows, words, mc.row_jumps(words, 4), 4, 1, delta, math.inf, np.zeros(2, dtype=np.int64),
                  Adaptation(10**9, 1.0, 0.5, 1e-3), skin, mc.ROW_MARGIN)
    return rows


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_a_trial_too_close_to_contact_for_the_fixed_point_copy_is_decided_in_float64(side):
    """The partner sits 1 +- 1e-9 from the trial position: both places round to one
    fixed-point copy, so only the float64 recheck can get both decisions right."""
    delta = 0.02
    seed, i, step = _first_trial(40, delta)
    pos = np.zeros((2, 3))
    pos[i] = [3.0, 0.5 + delta, 3.0]
    trial = pos[i] + step
    direction = 1.0 if step[0] >= 0 else -1.0
    near = [trial[0] + direction * (1.0 + s * 1e-9) for s in (-1.0, 1.0)]
    pos[1 - i] = [trial[0] + direction * (1.0 + side * 1e-9), trial[1], trial[2]]
    overlap = _brute_force_overlaps(pos, i, *trial, 6.0, 6.0)
    assert overlap == (side < 0)
    before = pos[i].copy()
    scale = _run_first_trial(pos, seed, delta, 6.0).scale
    assert np.rint(near[0] * scale) == np.rint(near[1] * scale)     # the copy cannot tell them apart
    assert np.array_equal(pos[i], trial) == (not overlap)
    assert np.array_equal(pos[i], before) == overlap


@settings(max_examples=150, deadline=None)
@given(length=st.floats(3.9, 300.0), x0=st.floats(0.0, 1.0), z0=st.floats(0.0, 1.0), height=st.floats(0.0, 60.0),
       angle=st.floats(0.0, 2.0 * math.pi), log_gap=st.floats(-10.0, -4.0), inside=st.booleans())
def test_a_trial_at_a_partner_near_contact_is_decided_as_in_float64_in_any_box(length, x0, z0, height, angle,
                                                                                log_gap, inside):
    """A partner 1 -+ 10^log_gap from the trial point, anywhere in boxes from 3.9 d to 300 d
    wide and at heights up to 60 d (fixed-point scales 2^20 to 2^26, bands 3.8e-6 to 6e-8):
    inside the band the float64 recheck decides, outside it the exact integer distance."""
    delta = 0.02
    seed, i, step = _first_trial(40, delta)
    pos = np.zeros((2, 3))
    pos[i] = [x0 * length, 0.5 + delta + height, z0 * length]
    pos[i, 0] %= length
    pos[i, 2] %= length
    trial = pos[i] + step
    trial[0] %= length
    trial[2] %= length
    gap = (-1.0 if inside else 1.0) * 10.0 ** log_gap
    pos[1 - i] = [(trial[0] + (1.0 + gap) * math.cos(angle)) % length, trial[1],
                  (trial[2] + (1.0 + gap) * math.sin(angle)) % length]
    overlap = _brute_force_overlaps(pos, i, *trial, length, length)
    assert overlap == inside
    _run_first_trial(pos, seed, delta, length)
    assert np.array_equal(pos[i], trial) == (not overlap)


def test_rounding_errors_that_add_up_in_all_three_coordinates_stay_inside_the_band():
    """The worst case of the fixed-point band: a partner just beyond contact along (1, 1, 1),
    every coordinate of the trial point rounded up and every one of the partner's copy
    rounded down by nearly half a unit, so the integer distance is short by ~sqrt(3)
    units and the squared one by ~2 sqrt(3) / 2^k.  The truth is no overlap, the copies say
    0.7 / 2^k inside it: the band sends it to the float64 recheck, and a band of 0.5 / 2^k
    fails this test."""
    delta, length = 0.02, 6.0
    seed, i, step = _first_trial(40, delta)
    pos = np.zeros((2, 3))
    pos[1 - i] = [0.5, 0.5, 0.5]                     # placeholders, far enough for the scale
    scale = build_neighbour_rows(pos, length, length, row_skin(delta)).scale
    trial = (np.floor(np.array([2.0, 1.0, 2.0]) * scale) + 0.501) / scale    # rounds up by 0.499
    pos[i] = trial - step
    trial = pos[i] + step                             # as the kernel forms it
    units = math.ceil(scale / math.sqrt(3.0) - 0.998)       # per coordinate: the copies' distance, in units
    pos[1 - i] = trial + (units + 0.998) / scale             # the partner's: truth just beyond contact
    low = np.rint(pos[1 - i] * scale) - pos[1 - i] * scale
    high = np.rint(trial * scale) - trial * scale
    assert np.all(low < -0.49) and np.all(high > 0.49)          # the errors add up
    copy_d2 = float(((np.rint(pos[1 - i] * scale) - np.rint(trial * scale)) ** 2).sum()) / scale ** 2
    assert copy_d2 < 1.0 - 0.5 / scale < 1.0 <= ((pos[1 - i] - trial) ** 2).sum()
    assert _run_first_trial(pos, seed, delta, length).scale == scale
    assert np.array_equal(pos[i], trial)             # no overlap: the move is made


def _settle_both_ways(pos, params, seed, monkeypatch):
    rows_pos, cells_pos = pos.copy(), pos.copy()
    rows_rng, cells_rng = stage_rng(seed, 1), stage_rng(seed, 1)
    a = settle(rows_pos, params, OBS6, rows_rng)
    with monkeypatch.context() as m:
        m.setattr(mc, "ROW_DELTA_MAX", -1.0)           # the cell search all the way
        b = settle(cells_pos, params, OBS6, cells_rng)
    return (rows_pos, a, rows_rng), (cells_pos, b, cells_rng)


@pytest.mark.parametrize("beta, tap", [(math.inf, "lift"), (math.inf, "dilation"), (4.0, "lift")])
def test_a_settle_on_the_rows_is_bit_for_bit_the_cell_search(bed, monkeypatch, beta, tap):
    pos = bed.copy()
    tap_lift(pos, 0.4) if tap == "lift" else tap_dilation(pos, 1.04)
    params = SettleParams(beta=beta, check_interval=83_333, max_steps=2_000_000)
    (p1, r1, g1), (p2, r2, g2) = _settle_both_ways(pos, params, 3, monkeypatch)
    assert r1.rereferenced > 0 and r2.rereferenced == 0     # the rows path really ran, and moved on
    assert np.array_equal(p1, p2)
    assert (r1.steps, r1.accepted, r1.delta, r1.history) == (r2.steps, r2.accepted, r2.delta, r2.history)
    assert np.array_equal(g1.random(4), g2.random(4))   # both left the stream at the same place


def test_a_settle_in_one_kernel_call_rebuilding_its_rows_is_bit_for_bit_the_cell_search(bed, monkeypatch):
    """No check between the trials, so every rebuild to a narrower skin happens inside
    the kernel's loop; the decisions and the stream are still those of the cell search."""
    pos = bed.copy()
    tap_lift(pos, 0.4)
    params = SettleParams(adapt_interval=1000, adapt_factor=0.99, check_interval=1_500_000, max_steps=1_500_000)
    (p1, r1, g1), (p2, r2, g2) = _settle_both_ways(pos, params, 4, monkeypatch)
    assert r1.rebuilds >= 2 and r1.checks == 1
    assert np.array_equal(p1, p2)
    assert (r1.steps, r1.accepted, r1.delta, r1.history) == (r2.steps, r2.accepted, r2.delta, r2.history)
    assert np.array_equal(g1.random(4), g2.random(4))


def test_a_pour_switching_from_cells_to_rows_is_bit_for_bit_the_cell_search(monkeypatch):
    pos = random_placement(288, 6.0, 6.0, stage_rng(8, 0), 0.3)
    params = SettleParams(delta0=0.5, check_interval=83_333, max_steps=4_000_000)
    (p1, r1, _), (p2, r2, _) = _settle_both_ways(pos, params, 8, monkeypatch)
    assert r1.delta < mc.ROW_DELTA_MAX < params.delta0    # it did switch
    assert np.array_equal(p1, p2) and r1.accepted == r2.accepted


def test_the_meta_of_a_pairs_other_end_is_its_entry_with_the_shifts_negated():
    """reverse_meta, which an accepted move writes into every partner's entry, is ent_meta
    of the back reference with both shifts negated, for every image of the pair."""
    lx, lz = 6.0, 7.0
    for sx in (-lx, 0.0, lx):
        for sz in (-lz, 0.0, lz):
            m = ent_meta(12345, sx, sz)
            back = reverse_meta(m, 678)
            assert back == ent_meta(678, -sx, -sz)
            assert (meta_rev(back), meta_shift_x(back, lx), meta_shift_z(back, lz)) == (678, -sx, -sz)


@settings(max_examples=300, deadline=None)
@given(st.floats(3.6, 2.0 ** 19), st.floats(3.6, 2.0 ** 19), st.floats(-1e3, 2.0 ** 19 - 1.0))
def test_the_fixed_point_scale_is_the_finest_power_of_two_that_keeps_the_coordinates_in_range(lx, lz, y_hi):
    scale = fixed_point_scale(lx, lz, y_hi)
    bound = max(2 * lx, 2 * lz, 2 * max(y_hi, 0.5) + 1)
    assert math.frexp(scale)[0] == 0.5
    assert bound * scale <= FIXED_LIMIT < 2 * bound * scale


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_rows_refuse_a_coordinate_bound_that_is_not_finite(bad):
    with pytest.raises(ValueError, match="finite"):
        fixed_point_scale(6.0, 6.0, bad)


def test_rows_refuse_coordinates_too_large_for_an_exact_fixed_point_band():
    fixed_point_scale(6.0, 6.0, 2.0 ** 19 - 1.0)
    with pytest.raises(ValueError, match="fixed-point range"):
        fixed_point_scale(6.0, 6.0, 2.0 ** 19)


def test_a_sphere_climbing_out_of_the_fixed_point_range_gets_rows_of_a_coarser_scale():
    """A dilute bed at beta ~ 0: spheres random-walk upwards past the height the rows'
    scale can hold (2^30 / scale); the trial that would go there stops the kernel, the
    rows are built afresh at a coarser scale, and they stay exact copies throughout."""
    pos = np.array([[1.0 + 1.2 * a, 0.5 + 0.1 * a, 1.0 + 0.9 * (a % 3)] for a in range(8)])
    delta = 0.1
    skin = row_skin(delta)
    rows = build_neighbour_rows(pos, 6.0, 6.0, skin)
    first_ceiling = FIXED_LIMIT / rows.scale
    words = pcg64_load(stage_rng(21, 1))
    jumps = mc.row_jumps(words, 5)
    window = np.zeros(2, dtype=np.int64)
    builds = 0
    for _ in range(20):
        delta, acc, nb, _, skin, rows = mc_steps_rows(pos, rows, words, jumps, 5, 100_000, delta, 1e-6, window,
                                                      Adaptation(10**9, 1.0, 0.5, 1e-3), skin, mc.ROW_MARGIN)
        builds += nb
        _check_rows(pos, rows, skin)
    assert pos[:, 1].max() > first_ceiling and builds >= 1
    assert FIXED_LIMIT / rows.scale > pos[:, 1].max()
