"""The shared core: cap volumes, the crystal, the free surface, profiles, contacts, neighbour search."""
import numpy as np
import pytest
from scipy import integrate

from simcore.grid import cell_order, find_pairs
from simcore.observables import (ObservationParams, observe, sphere_slab_volume, slab_solid_volume,
                                 free_surface_height)
from simcore.packings import fcc_crystal, random_placement
from simcore.rng import stage_rng
from conftest import periodic_distances

CLOSE_PACKED = np.pi / (3 * np.sqrt(2))
LAYER = 1 / np.sqrt(2)


@pytest.mark.parametrize("yc,a,b", [(0.0, -1, 1), (0.0, 0.0, 1.0), (0.3, 0.0, 0.5), (0.3, 0.1, 0.2),
                                    (2.0, 1.4, 1.6), (2.0, 2.6, 3.0), (0.5, 0.0, 0.05)])
def test_cap_volume_matches_numerical_integration(yc, a, b):
    area = lambda y: np.pi * max(0.25 - (y - yc) ** 2, 0.0)
    brute, _ = integrate.quad(area, a, b, points=[yc - 0.5, yc + 0.5], epsabs=1e-13)
    assert sphere_slab_volume(yc, a, b) == pytest.approx(brute, abs=1e-12)


def test_cap_volume_matches_monte_carlo_points_in_the_sphere():
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.5, 0.5, (2_000_000, 3))
    p = p[(p * p).sum(1) <= 0.25]
    inside = np.mean((p[:, 1] >= -0.1) & (p[:, 1] <= 0.35))
    expected = inside * np.pi / 6
    err = np.sqrt(inside * (1 - inside) / len(p)) * np.pi / 6
    assert abs(sphere_slab_volume(0.0, -0.1, 0.35) - expected) < 4 * err


def test_crystal_interior_is_close_packed():
    pos = fcc_crystal(12, 12, 24)
    a, b = 0.5 + 4 * LAYER, 0.5 + 18 * LAYER       # whole layer periods deep inside
    nu = slab_solid_volume(pos[:, 1].copy(), a, b) / (144 * (b - a))
    assert nu == pytest.approx(CLOSE_PACKED, abs=1e-12)
    assert CLOSE_PACKED == pytest.approx(0.7405, abs=1e-4)


def test_crystal_through_observe_and_its_contacts():
    pos = fcc_crystal(12, 12, 24)
    h_expected = 0.5 + 23 * LAYER + 0.5
    assert free_surface_height(pos, 12.0, 12.0, 0.0) == pytest.approx(h_expected)
    y_lo = 0.5 + 2 * LAYER
    margin = h_expected - (y_lo + 14 * LAYER)
    o = observe(pos, ObservationParams(12.0, 12.0, margin=margin, y_lo=y_lo - 1e-9, profile_top=20.0))
    assert o["nu"] == pytest.approx(CLOSE_PACKED, abs=1e-8)
    assert o["coordination"] == 12.0          # every interior FCC sphere has 12 touching neighbours
    assert o["coordination_distribution"][12] == 1.0
    assert o["floor_contacts"] == 144
    assert o["nu_global"] == pytest.approx(3456 * np.pi / 6 / (144 * h_expected))


def test_profiles_integrate_to_the_totals(dilute_bed):
    p = ObservationParams(6.0, 6.0, bin_width=0.05, profile_top=40.0)
    o = observe(dilute_bed, p)
    assert o["n_bar"].sum() == pytest.approx(1.0)
    assert o["n_bar_outside"] == pytest.approx(0.0, abs=1e-12)
    solid = (o["nu_profile"] * p.bin_width * 36.0).sum()
    assert solid == pytest.approx(288 * np.pi / 6, rel=1e-12)


def test_centres_outside_the_profile_are_counted_not_lost(dilute_bed):
    o = observe(dilute_bed, ObservationParams(6.0, 6.0, profile_top=5.0))
    above = np.mean(dilute_bed[:, 1] >= 5.0)
    assert above > 0
    assert o["n_bar_outside"] == pytest.approx(above)


@pytest.mark.parametrize("l", [2.0, 2.5, 3.7, 6.0])
def test_pair_search_finds_exactly_the_brute_force_pairs(l):
    rng = stage_rng(11, 0)
    pos = np.column_stack([rng.random(150) * l, rng.random(150) * 8, rng.random(150) * l])
    i, j = find_pairs(pos, l, l, 1.05)
    found = set(zip(i.tolist(), j.tolist()))
    r = periodic_distances(pos, l, l)
    brute = {(a, b) for a, b in zip(*np.nonzero(r <= 1.05)) if a < b}
    assert found == brute


def test_random_placement_never_overlaps(dilute_bed):
    assert periodic_distances(dilute_bed, 6.0, 6.0).min() >= 1.0
    assert dilute_bed[:, 1].min() >= 0.5


def test_random_placement_refuses_a_fill_it_cannot_reach():
    with pytest.raises(ValueError, match="fill_fraction"):
        random_placement(100, 6.0, 6.0, stage_rng(0, 0), fill_fraction=0.5)


def test_cell_order_numbers_layer_by_layer_and_keeps_every_sphere():
    pos = random_placement(300, 5.0, 4.0, stage_rng(3, 0))
    pos[::7, 0] += 5.0                       # unwrapped images sort with their wrapped cell
    order = cell_order(pos, 5.0, 4.0)
    assert sorted(order) == list(range(300))
    cells = np.column_stack([np.floor(pos[order, 1]), np.floor(pos[order, 2] % 4.0),
                             np.floor(pos[order, 0] % 5.0)])
    keys = [tuple(c) for c in cells]
    assert keys == sorted(keys)              # layer, then row, then column
    # neighbours in space are near in number: consecutive spheres of a layer are close
    gaps = np.abs(np.diff(pos[order, 1]))
    assert np.median(gaps) < 0.5 and np.median(np.abs(np.diff(pos[:, 1]))) > 2.0
