"""Hard-sphere Monte Carlo: the settle never creates overlaps, gravity only goes down at
beta = inf, Metropolis acceptance at finite beta, taps, termination and its budget."""
import math

import numpy as np
import pytest

from simcore.grid import make_geometry, cells_for
from simcore.mc_moves import Adaptation
from simcore.mc import (SettleParams, mc_steps, settle, settle_monitor, tap_lift, tap_dilation,
                        dilation_matching_lift, overlap_report, CELL_CAPACITY)
from simcore.observables import ObservationParams
from simcore.packings import fcc_crystal
from simcore.rng import stage_rng
from conftest import periodic_distances

OBS6 = ObservationParams(6.0, 6.0)
FAST = dict(check_interval=83_333, max_steps=3_000_000)


@pytest.fixture(scope="module")
def settled_bed():
    from simcore.packings import random_placement
    pos = random_placement(288, 6.0, 6.0, stage_rng(5, 0), 0.3)
    res = settle(pos, SettleParams(delta0=0.5, check_interval=83_333, max_steps=20_000_000), OBS6, stage_rng(5, 0))
    assert not res.budget_hit
    return pos, res


def _kernel_state(pos, lx=6.0, lz=6.0):
    geom = make_geometry(lx, lz, 0.0, float(pos[:, 1].max()) + 1.0, 1.0)
    return geom, cells_for(pos, geom, CELL_CAPACITY)


def test_poured_bed_has_no_overlap_and_a_loose_random_packing(settled_bed):
    pos, res = settled_bed
    assert periodic_distances(pos, 6.0, 6.0).min() >= 1.0
    assert pos[:, 1].min() >= 0.5
    assert 0.53 < settle_monitor(pos, OBS6) < 0.61   # loose random packing of a thin bed
    assert res.steps > 0 and res.checks >= 2


def test_taps_never_leave_an_overlap_or_a_sphere_below_the_floor(settled_bed):
    pos = settled_bed[0].copy()
    for k, tap in enumerate([lambda p: tap_lift(p, 0.5), lambda p: tap_dilation(p, 1.05)] * 2, start=1):
        tap(pos)
        settle(pos, SettleParams(**FAST), OBS6, stage_rng(5, k))
        dmin, ymin = overlap_report(pos, 6.0, 6.0)
        assert dmin >= 1.0 and ymin >= 0.5
        assert np.all((pos[:, 0] >= 0) & (pos[:, 0] < 6) & (pos[:, 2] >= 0) & (pos[:, 2] < 6))


def test_at_infinite_beta_no_accepted_move_raises_a_sphere(settled_bed):
    pos = settled_bed[0].copy()
    tap_lift(pos, 0.3)                      # leave room so that many moves are accepted
    geom, cells = _kernel_state(pos)
    rng = stage_rng(1, 1)
    window = np.zeros(2, dtype=np.int64)
    moved = 0
    for _ in range(20_000):
        before = pos.copy()
        mc_steps(pos, geom, cells, rng.random((1, 4)), 0.1, math.inf, window, Adaptation(10_000, 0.995, 0.5, 1e-3))
        dy = pos[:, 1] - before[:, 1]
        assert np.all(dy <= 0.0)
        moved += np.any(dy != 0)
    assert moved > 200        # the test saw real accepted moves


def test_uphill_acceptance_at_finite_beta_is_exp_minus_beta_dE():
    beta, delta = 3.0, 0.5
    pos = np.array([[3.0, 50.0, 3.0]])     # alone, far from the floor: only the energy decides
    geom, cells = _kernel_state(pos)
    rng = stage_rng(2, 1)
    window = np.zeros(2, dtype=np.int64)
    expected, accepted, uphill = [], 0, 0
    for _ in range(40_000):
        rnd = rng.random((1, 5))
        dy = delta * (1 - 2 * rnd[0, 2])
        pos[0, 1] = y0 = 50.0
        mc_steps(pos, geom, cells, rnd, delta, beta, window, Adaptation(10**9, 1.0, 0.5, 1e-3))
        if dy > 0:
            uphill += 1
            expected.append(math.exp(-beta * dy))
            accepted += pos[0, 1] != y0
        else:
            assert pos[0, 1] == y0 + dy     # downhill moves are always accepted
    p = np.array(expected)
    mean, sd = p.sum(), math.sqrt((p * (1 - p)).sum())
    assert abs(accepted - mean) < 4 * sd
    assert uphill > 15_000


def test_a_tap_with_gamma_zero_changes_nu_by_less_than_the_tolerance(settled_bed):
    pos = settled_bed[0].copy()
    before = settle_monitor(pos, OBS6)
    tap_lift(pos, 0.0)
    params = SettleParams(**FAST)
    settle(pos, params, OBS6, stage_rng(5, 1))
    assert abs(settle_monitor(pos, OBS6) - before) < params.tolerance


def test_lift_raises_every_sphere_by_gamma():
    pos = fcc_crystal(4, 4, 3)
    y = pos[:, 1].copy()
    tap_lift(pos, 0.25)
    assert np.array_equal(pos[:, 1], y + 0.25)


def test_dilation_keeps_floor_spheres_and_matches_the_lift_energy():
    pos = fcc_crystal(4, 4, 6)
    gamma = 0.25
    lam = dilation_matching_lift(pos, gamma)
    dilated = pos.copy()
    tap_dilation(dilated, lam)
    floor = pos[:, 1] == 0.5
    assert np.array_equal(dilated[floor], pos[floor])
    assert (dilated[:, 1] - pos[:, 1]).mean() == pytest.approx(gamma, rel=1e-12)
    assert lam > 1


def test_a_settle_that_cannot_converge_stops_at_its_budget_and_says_so(settled_bed):
    pos = settled_bed[0].copy()
    tap_lift(pos, 1.0)
    res = settle(pos, SettleParams(check_interval=1000, max_steps=5000, tolerance=1e-12), OBS6, stage_rng(1, 1))
    assert res.budget_hit and res.steps == 5000


def test_literal_reference_rule_stops_early_after_a_lift_and_the_height_guard_does_not(settled_bed):
    # after a lift the bulk region keeps its mass until the free surface moves
    base = settled_bed[0]
    literal, guarded = base.copy(), base.copy()
    tap_lift(literal, 0.25)
    tap_lift(guarded, 0.25)
    lit = settle(literal, SettleParams(monitor="nu", **FAST), OBS6, stage_rng(5, 1))
    gua = settle(guarded, SettleParams(monitor="nu_and_height", **FAST), OBS6, stage_rng(5, 1))
    assert gua.steps > lit.steps
    assert guarded[:, 1].mean() < literal[:, 1].mean()


def test_settle_parameters_are_checked():
    with pytest.raises(ValueError, match="delta_min"):
        SettleParams(delta0=0.1, delta_min=0.2)
    with pytest.raises(ValueError, match="monitor"):
        SettleParams(monitor="energy")


def test_random_streams_are_deterministic_and_distinct():
    assert np.array_equal(stage_rng(3, 2).random(5), stage_rng(3, 2).random(5))
    assert not np.array_equal(stage_rng(3, 2).random(5), stage_rng(3, 3).random(5))
    assert not np.array_equal(stage_rng(3, 2).random(5), stage_rng(4, 2).random(5))
