"""The DEM contact laws as separate units, and binary collisions through the full kernel."""
import math

import numpy as np
import pytest

from simcore.dem.laws import cube_root, walton_braun_normal, walton_braun_energy, walton_tangential, T_FLAG
from simcore.dem import Material, shortest_collision_time, collision_time

from dem_helpers import small_sim, run_until

K1 = 1.0e5


# --- Walton-Braun normal spring ---------------------------------------------

def test_normal_law_loads_on_k1_unloads_on_k2_and_never_pulls():
    e = 0.8
    k2 = K1 / e ** 2
    f, amax = walton_braun_normal(1e-5, 0.0, K1, k2)
    assert f == pytest.approx(K1 * 1e-5) and amax == 1e-5
    # unloading follows F = K2 (alpha - alpha0), alpha0 = alpha_max (1 - K1/K2)
    alpha0 = 1e-5 * (1 - K1 / k2)
    f, amax2 = walton_braun_normal(0.7e-5, amax, K1, k2)
    assert amax2 == amax and f == pytest.approx(k2 * (0.7e-5 - alpha0))
    # below alpha0: no force, no tension
    f, _ = walton_braun_normal(0.5 * alpha0, amax, K1, k2)
    assert f == 0.0
    # reloading past alpha_max rejoins the loading line
    f, amax3 = walton_braun_normal(1.2e-5, amax, K1, k2)
    assert amax3 == 1.2e-5 and f == pytest.approx(K1 * 1.2e-5)
    # equivalently F = max(0, min(K1 a, K2 (a - a0)))
    for a in np.linspace(0, 1e-5, 11):
        f, _ = walton_braun_normal(a, amax, K1, k2)
        assert f == pytest.approx(max(0.0, min(K1 * a, k2 * (a - alpha0))), abs=1e-12)


def test_normal_energy_returned_is_the_k2_triangle():
    e = 0.9
    k2 = K1 / e ** 2
    a = 2e-5
    # loaded to a: work K1 a^2 / 2 went in, K2 (a - a0)^2 / 2 = e^2 of it comes back
    assert walton_braun_energy(a, a, K1, k2) == pytest.approx(e ** 2 * 0.5 * K1 * a * a)


# --- Walton tangential law ---------------------------------------------------

def _cube_root_is_accurate():
    x = np.concatenate([np.linspace(0, 1, 1001), 10.0 ** -np.arange(1, 90, 0.7)])
    got = np.array([cube_root(v) for v in x])
    assert np.allclose(got, np.cbrt(x), rtol=1e-14, atol=0)


def test_cube_root_is_accurate():
    _cube_root_is_accurate()


def step_1d(state, ds, n_force, mu=0.5, k0=0.8 * K1):
    """Tangential law on the floor plane (n = y), slip along x."""
    tx, ty, tz, tm, rs, fl = state
    tx, ty, tz, tm, rs, fl, sl = walton_tangential(tx, ty, tz, tm, rs, fl, n_force, 0.0, 1.0, 0.0,
                                                   ds, 0.0, 0.0, mu, k0)
    return (tx, ty, tz, tm, rs, fl), sl


def test_monotonic_loading_follows_the_mindlin_like_curve():
    """dT/ds = K0 (1 - T/muN)^(1/3) from T = 0 integrates to
    T(s) = muN [1 - (1 - 2 K0 s / (3 muN))^(3/2)]; full sliding beyond s = 3 muN / (2 K0)."""
    mu, n_force, k0 = 0.5, 1.0, 0.8 * K1
    mun = mu * n_force
    state = (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    steps = 20000
    s_slide = 1.5 * mun / k0
    ds = s_slide / steps
    for k in range(1, steps + 1):
        state, _ = step_1d(state, -ds, n_force, mu, k0)   # slip -x: force grows along +x
        s = k * ds
        exact = mun * (1 - (1 - 2 * k0 * s / (3 * mun)) ** 1.5)
        assert state[0] == pytest.approx(exact, abs=2e-3 * mun)
        assert abs(state[0]) <= mun * (1 + 1e-12)
    for _ in range(100):
        state, sl = step_1d(state, -ds, n_force, mu, k0)
        assert sl and state[0] == pytest.approx(mun)


def test_turning_point_takes_the_current_force_and_restarts_with_k0():
    mu, n_force, k0 = 0.5, 1.0, 0.8 * K1
    mun = mu * n_force
    state = (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    ds = 1e-8
    for _ in range(400):
        state, _ = step_1d(state, -ds, n_force, mu, k0)
    t_turn = state[0]
    assert 0.2 * mun < t_turn < mun
    before = state[0]
    state, _ = step_1d(state, +ds, n_force, mu, k0)     # reverse
    assert state[5] == -1.0                                # decreasing branch
    assert state[4] * mun == pytest.approx(t_turn)         # T* = T at the reversal
    assert before - state[0] == pytest.approx(k0 * ds, rel=1e-12)   # bracket = 1: stiffness K0
    # unloading all the way: the decreasing branch reaches -muN with vanishing stiffness
    for _ in range(20000):
        state, sl = step_1d(state, +ds, n_force, mu, k0)
        assert abs(state[0]) <= mun * (1 + 1e-12)
    assert state[0] == pytest.approx(-mun)
    # hysteresis: reloading from -muN is a new turning point, T* = -muN, on the increasing
    # branch (in the lab frame; the law stores T* and the branch along u = T/|T| = -x)
    state, _ = step_1d(state, -ds, n_force, mu, k0)
    sign = np.sign(state[0])
    assert sign == -1.0
    assert state[4] * mun * sign == pytest.approx(-mun) and state[5] * sign == 1.0


def test_rotation_into_the_new_tangent_plane_keeps_the_magnitude():
    # T along x in the plane normal to y; the normal tilts slightly in the x-y plane
    th = 1e-3
    nx, ny = -math.sin(th), math.cos(th)
    tx, ty, tz, tm, rs, fl, sl = walton_tangential(0.1, 0.0, 0.0, 0.1, 0.0, 1.0, 1.0, nx, ny, 0.0,
                                                   0.0, 0.0, 0.0, 0.5, 0.8 * K1)
    assert math.hypot(tx, ty) == pytest.approx(0.1, rel=1e-14) and tm == pytest.approx(0.1, rel=1e-14)
    assert tx * nx + ty * ny == pytest.approx(0.0, abs=1e-16)


def test_turning_point_scales_with_the_normal_force_and_t_is_capped():
    mu, k0 = 0.5, 0.8 * K1
    state = (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    for _ in range(300):
        state, _ = step_1d(state, -1e-8, 1.0, mu, k0)
    state, _ = step_1d(state, 1e-8, 1.0, mu, k0)          # a turning point at T* ~ T
    tstar_over_mun = state[4]
    # halve N: r* = T*/(mu N) is kept, i.e. T* -> T* N/N_old; |T| capped at the new mu N if above it
    state2, sl = step_1d(state, 0.0, 0.5, mu, k0)
    assert state2[4] == tstar_over_mun
    assert state2[3] <= mu * 0.5 * (1 + 1e-12)
    assert sl == (state[3] > mu * 0.5)


def test_increase_is_decided_by_the_slip_along_t_not_by_the_magnitude():
    """A slip perpendicular to T changes its direction with K0 but is neither loading nor unloading."""
    mu, k0 = 0.5, 0.8 * K1
    state = (0.2, 0.0, 0.0, 0.2, 0.0, 1.0)
    tx, ty, tz, tm, rs, fl, sl = walton_tangential(*state, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1e-7, mu, k0)
    assert fl == 1.0 and rs == 0.0
    assert tz == pytest.approx(-k0 * 1e-7) and tx == pytest.approx(0.2)


# --- binary collisions through the kernel --------------------------------------

def head_on(e, v, offset, mu=0.0, n_coll=25.0):
    s = small_sim([[1.0, 2.0, 2.0], [2.0 + 1e-3 + offset, 2.0, 2.0]], e=e, g=0.0, mu=mu, n_coll=n_coll)
    s.vel[0, 0] = 0.5 * v
    s.vel[1, 0] = -0.5 * v
    run_until(s, lambda s: s.amax[0, 0] > 0, 10 ** 6, 10)
    steps = run_until(s, lambda s: s.amax[0, 0] == 0, 10 ** 6, 1)
    return (s.vel[1, 0] - s.vel[0, 0]) / v, steps * s.dt, s


def floor_impact(e, v, offset, mu=0.0):
    s = small_sim([[2.0, 0.5 + 1e-3 + offset, 2.0]], e=e, g=0.0, mu=mu)
    s.vel[0, 1] = -v
    run_until(s, lambda s: s.famax[0] > 0, 10 ** 6, 10)
    steps = run_until(s, lambda s: s.famax[0] == 0, 10 ** 6, 1)
    return s.vel[0, 1] / v, steps * s.dt, s


@pytest.mark.parametrize("e", [0.5, 0.9, 1.0])
@pytest.mark.parametrize("v", [0.01, 0.5, 3.0])
def test_head_on_sphere_sphere_restitution_is_e_at_any_speed(e, v):
    for offset in (0.0, 0.37e-3):
        e_meas, _, _ = head_on(e, v, offset)
        assert abs(e_meas - e) < 1e-3


@pytest.mark.parametrize("e", [0.5, 0.9, 1.0])
@pytest.mark.parametrize("v", [0.01, 0.5, 3.0])
def test_head_on_sphere_floor_restitution_is_e_at_any_speed(e, v):
    for offset in (0.0, 0.37e-3):
        e_meas, _, _ = floor_impact(e, v, offset)
        assert abs(e_meas - e) < 1e-3


def force_duration(s, max_steps=10 ** 5):
    """Time during which particle 0 feels a force (no gravity in these scenes)."""
    pushed = 0
    for step in range(max_steps):
        s.advance(step, 1)
        f = np.abs(s.frc[0]).max() > 0
        pushed += f
        if pushed and not f:
            return pushed * s.dt
    raise AssertionError("collision did not end")


def test_collision_lasts_the_binary_collision_time():
    m = Material(restitution=0.9, k1=K1)
    s = small_sim([[1.0, 2.0, 2.0], [2.001, 2.0, 2.0]], e=0.9, g=0.0)
    s.vel[0, 0], s.vel[1, 0] = 0.25, -0.25
    assert force_duration(s) == pytest.approx(collision_time(m, 0.5 * m.mass), abs=1.01 * s.dt)
    assert shortest_collision_time(m) == pytest.approx(collision_time(m, 0.5 * m.mass))
    s = small_sim([[2.0, 0.501, 2.0]], e=0.9, g=0.0)
    s.vel[0, 1] = -0.5
    assert force_duration(s) == pytest.approx(collision_time(m, m.mass), abs=1.01 * s.dt)


def test_oblique_spinning_impact_keeps_t_within_the_coulomb_limit():
    mu = 0.3
    s = small_sim([[1.0, 2.0, 2.0], [1.8, 2.0 + 0.55, 2.3]], e=0.9, g=0.0, mu=mu)
    s.vel[0] = [0.4, 0.1, 0.0]
    s.vel[1] = [-0.4, -0.3, 0.1]
    s.omg[0] = [30.0, -10.0, 50.0]
    mat = s.material
    touched = 0
    slid = 0
    for step in range(3000):
        s.advance(step, 1)
        if s.amax[0, 0] > 0:
            touched += 1
            dx = s.pos[0] - s.pos[1]
            alpha = mat.diameter - np.linalg.norm(dx)
            fn = max(0.0, min(mat.k1 * alpha, mat.k2 * alpha - (mat.k2 - mat.k1) * s.amax[0, 0]))
            t = s.th[0, 0, :3]
            assert np.linalg.norm(t) <= mu * fn * (1 + 1e-12) + 1e-300
            assert abs(t @ dx) <= 1e-12 * np.linalg.norm(t) * np.linalg.norm(dx) + 1e-300   # in the tangent plane
            slid += np.linalg.norm(t) >= mu * fn * (1 - 1e-9) and fn > 0
    assert touched > 10 and slid > 0


def test_a_bed_spanning_many_list_blocks_feels_the_sum_of_its_pair_and_floor_forces():
    """A squeezed crystal of 800 spheres: 4480 touching pairs and 80 floor contacts, so
    the contact list spans five blocks (contact_list.BLOCK lanes each) and the floor lanes
    share the last pair block.  The first force evaluation (no slip yet: no tangential
    force) must put on every sphere the sum, over its pairs and the floor, of the
    loading force K1 alpha along the line of centres, computed here pair by pair."""
    from simcore.dem import contact_list
    from simcore.packings import fcc_crystal
    squeeze, nx, nz = 0.998, 8, 10
    pos = fcc_crystal(nx, nz, 10) * squeeze        # every neighbour (12, 8 in the top and bottom layers) 0.002 d inside contact
    lx, lz = nx * squeeze, nz * squeeze
    s = small_sim(pos, mu=0.3, lx=lx, lz=lz, k1=1.0e5)
    d, n = s.material.diameter, len(pos)
    sep = pos[:, None, :] - pos[None, :, :]
    sep[..., 0] -= lx * np.round(sep[..., 0] / lx)
    sep[..., 2] -= lz * np.round(sep[..., 2] / lz)
    r = np.linalg.norm(sep, axis=2)
    touching = (r < 1.0) & ~np.eye(n, dtype=bool)
    assert touching.sum() == 2 * 4480 and 4480 + 80 > 4 * contact_list.BLOCK
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(touching, 1.0e5 * (1.0 - r) * d / r, 0.0)[..., None] * sep   # on the row's sphere
    expect = f.sum(axis=1)
    alpha_floor = np.maximum(0.5 - pos[:, 1], 0.0) * d
    assert np.count_nonzero(alpha_floor) == 80
    expect[:, 1] += 1.0e5 * alpha_floor - s.mass * 9.81
    assert np.abs(s.frc - expect).max() < 1e-10 * 1.0e5 * 0.002 * d     # rounding only (~1e-12 of a contact force)
    assert np.abs(s.trq).max() == 0.0


def test_a_contact_list_for_more_spheres_than_a_lane_can_name_is_refused():
    """A lane names its partner in the low PARTNER_BITS of cj (the image's shift codes sit
    above them), so a larger bed would silently alias partners: refused before any storage
    is allocated."""
    from simcore.dem import contact_list
    too_many = int(contact_list.PARTNER) + 1
    with pytest.raises(ValueError, match="more than"):
        contact_list.allocate(too_many, 8)


def test_the_contact_list_follows_the_laws_contact_by_contact_through_reversals_and_separations():
    """The list's branch-free laws (`_laws_block`, then `_laws_general` for the lanes outside
    the regular case), with the history kept in S (the branch flag as the sign of |T|),
    against `walton_braun_normal` and `walton_tangential` applied lane by lane.  The lanes
    are loaded and unloaded, their normals turn, their slip reverses again and again and
    some of them separate and touch again; the branch flag read back from S must be the
    law's, +1 or -1 while touching and 0 after a separation."""
    from simcore.dem import contact_list as C
    rng = np.random.default_rng(7)
    m, npair = 48, 36
    d, k1, e = 0.02, 1.0e5, 0.9
    rad, k2, k0, mu, dt = d / 2, k1 / e ** 2, 0.8 * k1, 0.3, 2.0e-6
    B, H = np.zeros(C.TEMP * C.ROW), np.zeros(C.WIDTH)
    reach = np.where(np.arange(m) < npair, d, rad)
    axis = rng.normal(size=(m, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    axis[npair:] = (0.0, 1.0, 0.0)                    # the floor lanes' normal is +y
    depth = rng.uniform(-0.3e-3, 1.0e-3, m) * d        # mean overlap; some lanes mostly apart
    phase = rng.uniform(0, 2 * np.pi, (m, 4))
    ref = {c: dict(am=0.0, th=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) for c in range(m)}
    flags, record = set(), np.zeros(6)
    for step in range(1200):
        t = step / 1200.0
        for c in range(m):
            turn = 0.3 * np.sin(2 * np.pi * t + phase[c, 0]) * (c < npair)
            n = axis[c] + turn * np.cross(axis[c], (0.0, 0.0, 1.0))
            n /= np.linalg.norm(n)
            alpha = depth[c] + 0.8e-3 * d * np.sin(6 * np.pi * t + phase[c, 1])
            sep = (reach[c] - alpha) * n
            slip = 0.05 * np.array([np.sin(40 * np.pi * t + phase[c, 2]), 0.3, np.cos(26 * np.pi * t + phase[c, 3])])
            for k, v in zip((C.C_DX, C.C_DY, C.C_DZ, C.C_DVX, C.C_DVY, C.C_DVZ), (*sep, *slip)):
                B[k + c] = v
            for k in (C.C_WX, C.C_WY, C.C_WZ):
                B[k + c] = 0.0
        C._laws_block(B, H, m, npair, d, rad, k1, k2, k0, mu, dt)
        C._laws_general(B, H, m, npair, d, rad, k1, k2, k0, mu, dt)
        for c in range(m):
            sep = np.array([B[C.C_DX + c], B[C.C_DY + c], B[C.C_DZ + c]])
            r = np.linalg.norm(sep)
            n = sep / r
            alpha = reach[c] - r
            s = ref[c]
            if alpha > 0.0:
                fn, s["am"] = walton_braun_normal(alpha, s["am"], k1, k2)
                ds = np.array([B[C.C_DVX + c], B[C.C_DVY + c], B[C.C_DVZ + c]]) * dt
                *th, _ = walton_tangential(*s["th"], fn, *n, *ds, mu, k0)
                s["th"] = tuple(th)
            else:
                fn, s["am"], s["th"] = 0.0, 0.0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            am = C._history_out(H, c, record)
            assert am == pytest.approx(s["am"], rel=1e-9, abs=1e-18)
            assert record[T_FLAG] == s["th"][T_FLAG]                        # the branch flag exactly
            assert record[:T_FLAG] == pytest.approx(s["th"][:T_FLAG], rel=1e-7, abs=1e-9 * mu * k1 * d * 1e-3)
            f = np.array([B[C.C_FX + c], B[C.C_FY + c], B[C.C_FZ + c]])
            assert f == pytest.approx(fn * n + np.array(s["th"][:3]), rel=1e-7, abs=1e-9)
            flags.add((s["th"][T_FLAG], alpha > 0.0))
    # every state of the flag was met: increasing and decreasing while touching, 0 apart
    assert {(1.0, True), (-1.0, True), (0.0, False)} <= flags
