"""DEM dynamics: integrator, floor, protocols, stability checks, history, checkpoints."""
import math
import os
import platform
import subprocess
import sys

import numpy as np
import pytest

from simcore.dem import (DEMInstability, DEMParams, DEMSimulation, DEMTimestepError, Drive, Integrator,
                         Material, choose_dt, shortest_collision_time, stable_dt_bound)
from simcore.dem import kernels as K
from simcore.packings import fcc_crystal
from simcore.rng import stage_rng

from dem_helpers import MXCSR_DENORMAL, MXCSR_UNDERFLOW, small_sim, x86_fp_flags_raised


def test_free_fall_follows_the_parabola():
    s = small_sim([[2.0, 30.0, 2.0]], g=9.81)
    n = 2000
    s.advance(0, n)
    t = n * s.dt
    d = s.material.diameter
    assert s.pos[0, 1] == pytest.approx(30.0 * d - 0.5 * 9.81 * t * t, rel=1e-12)
    assert s.vel[0, 1] == pytest.approx(-9.81 * t, rel=1e-12)


def test_floor_follows_the_prescribed_half_sine():
    f, gamma = 7.5, 0.5
    a = Drive.amplitude_from_gamma(gamma, f, 9.81)
    drive = Drive(frequency=f, amplitude=a, relax_time=0.0)
    assert drive.gamma(9.81) == pytest.approx(gamma)
    assert drive.motion_time == pytest.approx(1 / (2 * f))
    w = 2 * math.pi * f
    for t in np.linspace(0, 0.1, 57):
        expect = a * math.sin(w * t) if t < 1 / (2 * f) else 0.0
        assert K.floor_height(t, a, w, drive.motion_time) == pytest.approx(expect, abs=1e-18)
    # the sphere on it feels the floor where the prescription puts it, at every step
    mat = Material(friction=0.0, k1=1.0e5)
    s = small_sim([[2.0, 0.5, 2.0]], mu=0.0, drive=drive)
    s._set_drive(a, w, drive.motion_time)
    touched = 0
    for step in range(int(1.3 * drive.motion_time / s.dt)):
        s.advance(step, 1)
        yf = a * math.sin(w * (step + 1) * s.dt) if (step + 1) * s.dt < drive.motion_time else 0.0
        alpha = 0.5 * mat.diameter - (s.pos[0, 1] - yf)
        expect = max(0.0, min(mat.k1 * alpha, mat.k2 * alpha - (mat.k2 - mat.k1) * s.famax[0])) if alpha > 0 else 0.0
        # frc holds the force after the closing half kick was applied: gravity + floor
        assert s.frc[0, 1] + s.mass * 9.81 == pytest.approx(expect, rel=1e-9, abs=1e-12)
        touched += alpha > 0
    assert touched > 100


def test_sphere_launched_sliding_ends_rolling_at_five_sevenths():
    mat = Material(friction=0.2, k1=1.0e5)
    sag = mat.mass * 9.81 / mat.k1
    s = small_sim([[2.0, 0.5 - sag / mat.diameter, 2.0]], mu=0.2)
    v0 = 0.3
    s.vel[0, 0] = v0
    steps = int(1.0 * v0 / (0.2 * 9.81) / s.dt)        # about 3.5 sliding times
    step = 0
    for _ in range(steps):
        step += s.advance(step, 1)
        t = s.fth[0, :3]
        fn = s.frc[0, 1] + s.mass * 9.81            # floor normal force
        assert np.linalg.norm(t) <= 0.2 * max(fn, 0.0) * (1 + 1e-9) + 1e-300
    # average over the residual stick oscillation of the tangential spring
    v = []
    for _ in range(2000):
        step += s.advance(step, 1)
        v.append(s.vel[0, 0])
    assert np.mean(v) == pytest.approx(5.0 / 7.0 * v0, rel=1e-3)
    # rolling without slip: v = -omega_z R
    assert np.mean(v) == pytest.approx(-s.omg[0, 2] * 0.5 * mat.diameter, rel=2e-3)


def bouncing_bed_energy_error(n_coll):
    pos = fcc_crystal(4, 4, 2) + np.array([0.0, 1.0, 0.0])        # 32 spheres dropped from 1 d
    s = small_sim(pos, mu=0.0, e=1.0, n_coll=n_coll)
    e0 = s.mechanical_energy()
    t_end = 0.15
    steps = int(round(t_end / s.dt))
    dev = 0.0
    done = 0
    chunk = max(1, steps // 300)
    while done < steps:
        done += s.advance(done, min(chunk, steps - done))
        dev = max(dev, abs(s.mechanical_energy() - e0))
    return dev / (s.n * s.mass * 9.81 * s.material.diameter)


def test_elastic_frictionless_bed_conserves_energy_to_second_order():
    err1 = bouncing_bed_energy_error(25.0)
    err2 = bouncing_bed_energy_error(50.0)
    assert err1 < 1e-2
    assert 2.5 < err1 / err2 < 6.0          # halving dt divides the error by about 4


def test_bed_at_rest_carries_its_weight_on_the_floor():
    p = DEMParams(n=48, lx=4.0, lz=4.0, material=Material(friction=0.1), initial="crystal")
    s = DEMSimulation(p)
    diag = s.prepare(stage_rng(0, 0))
    assert diag["dem_kinetic_energy"] < p.pour.ke_threshold
    # time average of the floor force (the bed still rings a little at rest)
    forces = []
    step = 0
    for _ in range(200):
        step += s.advance(step, 10)
        forces.append(s.floor_force())
    # the residual ringing (kinetic energy below the threshold) leaves a momentum change of
    # order N m v_rms over the window; 1 % covers it
    assert np.mean(forces) == pytest.approx(s.n * s.mass * 9.81, rel=1e-2)


def test_unstable_dt_is_refused_unless_forced():
    mat = Material()
    bound = stable_dt_bound(mat)
    assert choose_dt(mat, Integrator()) == pytest.approx(shortest_collision_time(mat) / 25)
    assert choose_dt(mat, Integrator()) < bound
    with pytest.raises(DEMTimestepError, match="stable bound"):
        choose_dt(mat, Integrator(dt=1.5 * bound))
    assert choose_dt(mat, Integrator(dt=1.5 * bound, force_dt=True)) == 1.5 * bound


def test_blow_up_is_caught_with_a_diagnostic():
    mat = Material(restitution=1.0, friction=0.0, k1=1.0e5)
    pos = fcc_crystal(4, 4, 3)
    s = small_sim(pos, e=1.0, dt=20 * stable_dt_bound(mat), force_dt=True)
    with pytest.raises(DEMInstability, match="particle") as info:
        s.settle("the test settle")
    assert "the test settle" in str(info.value)


def test_contact_history_survives_a_neighbour_list_rebuild():
    """Two runs of a sheared pair, one with a forced rebuild mid-contact, agree."""
    runs = []
    for forced in (False, True):
        s = small_sim([[1.0, 2.0, 2.0], [2.0, 2.0, 2.0], [3.2, 2.0, 2.0]], mu=0.3, g=0.0)
        s.vel[0] = [0.01, 0.02, 0.0]           # approach slowly and shear
        s.vel[1] = [-0.01, -0.02, 0.01]
        s.advance(0, 8)
        k = list(s.nb[0, :s.nbn[0]]).index(1)
        assert s.amax[0, k] > 0 and s.th[0, k, 3] > 0       # a loaded contact with a tangential force
        if forced:
            before = (s.amax[0, k], s.th[0, k].copy())
            s.ref[:] = 1e9                       # every sphere "moved": the next step rebuilds
        s.advance(8, 1)
        if forced:
            assert s.D[K.D_REBUILDS] >= 1
        s.advance(9, 6)
        k = list(s.nb[0, :s.nbn[0]]).index(1)
        runs.append((s.amax[0, k], s.th[0, k].copy(), s.pos.copy()))
    assert runs[1][0] == runs[0][0]
    assert np.allclose(runs[1][1], runs[0][1], rtol=1e-12, atol=0)
    assert np.allclose(runs[1][2], runs[0][2], rtol=1e-14, atol=0)


def test_frictionless_scenes_allocate_no_rotation_or_tangential_state():
    s = small_sim([[2.0, 0.5, 2.0]], mu=0.0)
    assert s.omg is None and s.trq is None and s.th is None and s.fth is None
    ck = s.checkpoint()
    assert not any(k in ck for k in ("dem_omg", "dem_trq", "dem_th", "dem_fth"))


def test_resume_from_a_checkpoint_repeats_the_run_bit_for_bit():
    drive = Drive(frequency=15.0, amplitude=0.3 * 0.02, relax_time=0.02)
    p = DEMParams(n=48, lx=4.0, lz=4.0, material=Material(friction=0.1), initial="crystal", drive=drive)
    a = DEMSimulation(p)
    a.prepare(stage_rng(0, 0))
    a.tap(1)
    ck = {k: v.copy() for k, v in a.checkpoint().items()}
    a.tap(2)
    b = DEMSimulation(p)
    b.restore(ck)
    b.tap(2)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.th, b.th)


def test_renumbering_the_spheres_keeps_every_contact_and_the_motion():
    """A tapped bed come to rest (touching pairs carrying tangential forces) renumbered at random:
    every pair keeps its overlap history and its tangential force, reversed where the pair
    changed rows, so the next 300 steps follow the run that was not renumbered to
    rounding (only the order of the sums changed); positions are handed out by label.
    A pair's force kept unreversed would be wrong by 2|T| (measured: 1e-7 d apart after them)."""
    drive = Drive(frequency=15.0, amplitude=0.1 * 0.02, relax_time=0.3)     # Gamma = 1.8
    p = DEMParams(n=48, lx=4.0, lz=4.0, material=Material(friction=0.3), initial="crystal", drive=drive)
    a = DEMSimulation(p)
    a.prepare(stage_rng(0, 0))
    a.tap(1)
    b = DEMSimulation(p)
    b.restore(a.checkpoint())
    _, loaded, _, floor = a.census()
    assert loaded > 150 and floor > 0.9 * 48 * a.mass * 9.81         # at rest, loaded
    assert (np.abs(a.th[..., :3]).sum(-1) > 0).sum() > 150        # the pairs carry tangential forces
    b.renumber(np.random.default_rng(1).permutation(48))
    assert not np.array_equal(a.label, b.label) and np.array_equal(np.sort(b.label), np.arange(48))
    assert np.allclose(b.positions_in_d(), a.positions_in_d(), rtol=0, atol=1e-12)
    for x, y in zip(a.census(), b.census()):                      # energy, loaded, sliding, floor force
        assert x == pytest.approx(y, rel=1e-12)
    for s in (a, b):
        s._set_drive(0.0, 0.0, 0.0)
        s.advance(0, 300)
    assert np.abs(b.positions_in_d() - a.positions_in_d()).max() < 1e-10
    c = DEMSimulation(p)                                           # and the numbering survives a checkpoint
    c.restore(b.checkpoint())
    assert np.array_equal(c.label, b.label) and np.array_equal(c.positions_in_d(), b.positions_in_d())


def test_a_tap_numbers_a_given_bed_by_cell_and_every_sphere_keeps_its_label():
    """A crystal given in shuffled order: the first tap numbers it cell by cell; a tap too
    weak to move anything (Gamma = 0.1) leaves each labelled sphere where it was given."""
    bed = fcc_crystal(4, 4, 3)[np.random.default_rng(2).permutation(48)]
    a = Drive.amplitude_from_gamma(0.1, 7.5, 9.81)
    p = DEMParams(n=48, lx=4.0, lz=4.0, material=Material(friction=0.1), initial="given",
                  drive=Drive(frequency=7.5, amplitude=a, relax_time=0.1))
    s = DEMSimulation(p, positions_in_d=bed)
    s.prepare(stage_rng(0, 0))
    before = s.positions_in_d()
    s.tap(1)
    assert not np.array_equal(s.label, np.arange(48))
    cells = s.pos[:, 1] // s.material.diameter                     # slots now run layer by layer
    assert np.all(np.diff(cells) >= 0)
    assert np.abs(s.positions_in_d() - before).max() < 1e-4        # in d: each label where it was
    assert np.abs(before - bed).max() < 0.01                       # the settle moved them by under 1 % of d


def test_a_run_does_not_depend_on_how_it_is_split_into_kernel_calls():
    """The frictional kernel works from a contact list that it builds in every call and
    again as the spheres move; the result may not depend on the call boundaries."""
    drive = Drive(frequency=15.0, amplitude=0.3 * 0.02, relax_time=0.02)
    p = DEMParams(n=48, lx=4.0, lz=4.0, material=Material(friction=0.3), initial="crystal", drive=drive)
    runs = []
    # 40 000 steps: thrown off the floor, in flight and landing again (new contacts)
    for chunks in ([40000], [1] * 50 + [7, 913, 1, 1, 1006] + [1] * 22 + [1000, 20000, 1, 1, 3, 16995]):
        s = DEMSimulation(p)
        s.prepare(stage_rng(0, 0))
        s._set_drive(drive.amplitude, 2 * np.pi * drive.frequency, drive.motion_time)   # the bed is thrown
        step = 0
        for c in chunks:
            step += s.advance(step, c)
        assert step == 40000
        runs.append(s)
    a, b = runs
    assert a.D[K.D_REBUILDS] > 0                     # contacts opened, closed and were rebuilt
    for name in ("pos", "vel", "omg", "amax", "th", "famax", "fth"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_the_contact_list_margin_changes_nothing_but_speed():
    """The contact list holds the pairs closer than (1 + margin) d and is looked at again
    (`contact_list.revalidate`) or built again before a pair outside it can touch.
    Listing every neighbour-list pair (margin 0.2 d, above the skin) must give the
    same run bit for bit: a touching pair the list missed, or history lost at a
    build, would show."""
    drive = Drive(frequency=15.0, amplitude=0.3 * 0.02, relax_time=0.02)
    p = DEMParams(n=48, lx=4.0, lz=4.0, material=Material(friction=0.3), initial="crystal", drive=drive)
    runs = []
    for margin in (None, 0.2):
        s = DEMSimulation(p)
        if margin is not None:
            s.P[K.P_MARGIN] = margin * p.material.diameter
        s.prepare(stage_rng(0, 0))
        s._set_drive(drive.amplitude, 2 * np.pi * drive.frequency, drive.motion_time)   # the bed is thrown
        assert s.advance(0, 40000) == 40000          # up, in flight and landing again (new contacts)
        runs.append(s)
    a, b = runs
    assert a.D[K.D_LIST_CHECKS] > 100 and b.D[K.D_LIST_CHECKS] == 0   # the narrow list was looked at again and again
    assert a.D[K.D_LIST_BUILDS] > b.D[K.D_LIST_BUILDS]    # and built again when a pair outside it had come close
    for name in ("pos", "vel", "omg", "amax", "th", "famax", "fth"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_vibration_is_rounded_to_whole_half_periods():
    dr = Drive(mode="vibration", frequency=10.0, amplitude=1e-3, duration=0.12)
    assert dr.motion_time == pytest.approx(0.15)


@pytest.mark.slow
@pytest.mark.parametrize("mu", [0.0, 0.1])
def test_reference_pour_and_taps(mu):
    from benchmarks.dem_throughput import reference_params
    s = DEMSimulation(reference_params(mu, k1=Material().k1))     # the default K1
    diag = s.prepare(stage_rng(0, 0))
    from simcore.observables import observe, ObservationParams
    nu = observe(s.positions_in_d(), ObservationParams(12.0, 12.0))["nu"]
    if mu == 0.0:
        assert 0.62 < nu < 0.65                  # random close packing
    else:
        assert 0.55 < nu < 0.64                  # friction gives looser beds
    assert diag["dem_floor_load"] == pytest.approx(1.0, abs=0.05)
    for k in (1, 2):
        d = s.tap(k)
        assert d["dem_max_overlap"] < 0.01       # well below 1 % of d in the Gamma = 2 tap


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="reads the x86 MXCSR flags")
def test_a_frictional_bed_computes_with_no_subnormal_number():
    """Walton's bracket is exactly 0 for a sliding contact and for a listed pair that does
    not touch; its cube root from 0 once started at 2^-342, whose cube is subnormal, and
    an Intel core takes a microcode assist for every subnormal operand, which slows the
    law pass of a bed at rest.  Through the settle of a frictional bed and a tap
    (sliding, separating, landing and resting contacts), the x86 status flags may record
    neither a subnormal operand nor an underflow."""
    drive = Drive(frequency=15.0, amplitude=0.3 * 0.02, relax_time=0.05)
    p = DEMParams(n=48, lx=4.0, lz=4.0, material=Material(friction=0.3), initial="crystal", drive=drive)
    s = DEMSimulation(p)
    flags = x86_fp_flags_raised(lambda: s.prepare(stage_rng(0, 0)))
    assert s.census()[2] > 10                                     # the settled bed has sliding contacts
    flags |= x86_fp_flags_raised(lambda: s.tap(1))
    assert not flags & (MXCSR_DENORMAL | MXCSR_UNDERFLOW), hex(flags)


_TAP_48 = """
import sys
import numpy as np
from simcore.dem import DEMParams, DEMSimulation, Drive, Material
from simcore.rng import stage_rng
p = DEMParams(n=48, lx=4.0, lz=4.0, material=Material(friction=0.3), initial="crystal",
              drive=Drive(frequency=15.0, amplitude=0.3 * 0.02, relax_time=0.05))
s = DEMSimulation(p)
s.prepare(stage_rng(0, 0))
s.tap(1)
np.savez(sys.argv[1], **s.checkpoint())
"""


@pytest.mark.slow
def test_512_bit_vectors_give_the_bits_of_256_bit_ones(tmp_path):
    """simcore lets LLVM use 512-bit vectors on AVX-512 hosts; every lane does the same IEEE
    operations at any width, so a settle and a tap (friction, landing) must come out bit
    for bit as from a build that prefers 256-bit vectors (a node without AVX-512)."""
    from numba.core.codegen import get_host_cpu_features
    features = get_host_cpu_features()
    if "+avx512f" not in features.split(","):
        pytest.skip("no AVX-512 on this host")
    runs = {}
    for name, extra in (("512", "-prefer-256-bit"), ("256", "+prefer-256-bit")):
        env = dict(os.environ, NUMBA_CPU_FEATURES=f"{features},{extra}", NUMBA_CACHE_DIR=str(tmp_path / name))
        out = tmp_path / f"{name}.npz"
        subprocess.run([sys.executable, "-c", _TAP_48, str(out)], env=env, check=True)
        runs[name] = np.load(out)
    assert runs["512"].files == runs["256"].files
    for key in runs["512"].files:
        assert np.array_equal(runs["512"][key], runs["256"][key]), key


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="builds for baseline x86-64")
def test_a_cpu_without_fma_gives_the_bits_of_this_one(tmp_path):
    """The laws' fused multiply-adds are written out (`simcore.intrinsics.fma`, LLVM's llvm.fma), so a run
    has the same bits on every node of a cluster: one FMA instruction where the CPU has it,
    libm's fma where it has not.  A build for baseline x86-64 (no FMA, no AVX, scalar code)
    must give a settle and a tap bit for bit as this host's build.  Left to the compiler's
    contraction (fastmath "contract"), only the host's build would fuse, and this fails."""
    runs = {}
    # this host's build from the project's kernel cache (compiled by the tests before), the
    # baseline one into a cache of its own
    for name, cpu in (("host", {}), ("baseline", {"NUMBA_CACHE_DIR": str(tmp_path / "cache"),
                                                  "NUMBA_CPU_NAME": "x86-64", "NUMBA_CPU_FEATURES": ""})):
        out = tmp_path / f"{name}.npz"
        subprocess.run([sys.executable, "-c", _TAP_48, str(out)], env=dict(os.environ, **cpu), check=True)
        runs[name] = np.load(out)
    assert runs["host"].files == runs["baseline"].files
    for key in runs["host"].files:
        assert np.array_equal(runs["host"][key], runs["baseline"][key]), key
