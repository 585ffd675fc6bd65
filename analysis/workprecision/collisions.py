"""DEM binary collisions against dt = t_c/n (`dem_collisions`): errors in the restitution,
the post-collision tangential and angular velocity and the kinetic energy, and the
convergence order.  A study of the integrator itself, so it drives `DEMSimulation`'s
stepping (`advance`) and reads its state arrays (`vel`, `omg`, `amax`, `famax`)
directly rather than going through the realization interface."""
import math
import time
from dataclasses import dataclass

import numpy as np
import xarray as xr

from simcore.dem import DEMParams, DEMSimulation, Integrator, Material, collision_time


QUANTITIES = {
    # name: (units, long name)
    "restitution": ("1", "|e_meas - e_ref|, normal coefficient of restitution"),
    "tangential_velocity": ("1", "|v_t - v_t,ref| / v_n, post-collision tangential velocity of the centre(s)"),
    "angular_velocity": ("1", "|omega - omega_ref| (d/2) / v_n, post-collision angular velocity"),
    "energy": ("1", "|E_after/E_before - ref|, kinetic energy kept by the collision"),
}
CASES = ("head_on_sphere_sphere", "head_on_sphere_floor", "oblique_sphere_sphere", "oblique_sphere_floor")



@dataclass(frozen=True)
class CollisionSetup:
    restitution: float = 0.9
    friction: float = 0.1
    k1: float = 1.0e6                 # N/m (the material default)
    normal_speed: float = 0.5         # m/s, relative approach speed along the line of centres
    tangential_speed: float = 1.0     # m/s, relative tangential speed of an oblique impact
    phases: tuple = (0.1, 0.4, 0.7)   # where within a step the contact begins; the error is the max over them


def _collision_sim(case, n, setup: CollisionSetup, phase):
    """A two-sphere (or one sphere and the floor) scene with g = 0 whose contact starts
    (2 + phase) steps after t = 0.  Returns (sim, steps to run, normal unit vector at start)."""
    mat = Material(restitution=setup.restitution, friction=setup.friction, k1=setup.k1)
    d = mat.diameter
    floor = case.endswith("floor")
    oblique = case.startswith("oblique")
    m_red = mat.mass if floor else 0.5 * mat.mass
    t_c = collision_time(mat, m_red)
    # dt from the sphere-sphere collision time, as choose_dt does for every scene
    dt = collision_time(mat, 0.5 * mat.mass) / n
    vn, vt = setup.normal_speed, (setup.tangential_speed if oblique else 0.0)
    t_touch = (2.0 + phase) * dt            # contact begins then; the spheres are then on the x axis
    gap = vn * t_touch / d
    if floor:
        pos = [[2.0, 0.5 + gap, 2.0]]
    else:
        pos = [[1.0, 2.0, 2.0], [2.0 + gap, 2.0 + vt * t_touch / d, 2.0]]
    p = DEMParams(n=len(pos), lx=4.0, lz=4.0, material=mat, gravity=0.0,
                  integrator=Integrator(dt=dt, force_dt=True), initial="given", settle_initial=False)
    sim = DEMSimulation(p, positions_in_d=np.array(pos))
    sim.prepare(None)
    if floor:
        sim.vel[0] = [vt, -vn, 0.0]
    else:                            # centre-of-mass frame, normal along x, tangential along y
        sim.vel[0] = [0.5 * vn, 0.5 * vt, 0.0]
        sim.vel[1] = [-0.5 * vn, -0.5 * vt, 0.0]
    steps = int(math.ceil(3.0 + 1.6 * t_c / dt)) + 2
    return sim, steps


def _in_contact(sim, floor):
    if floor:
        return sim.pos[0, 1] < 0.5 * sim.material.diameter or sim.famax[0] > 0
    r = np.linalg.norm(sim.pos[1] - sim.pos[0])
    return r < sim.material.diameter or sim.amax[0, :sim.nbn[0]].max(initial=0.0) > 0


def collision_outcome(case, n, setup: CollisionSetup = CollisionSetup(), phase=0.5, repeats=3):
    """Run one binary collision at dt = t_c/n and return its outcome:
    restitution, tangential velocity and angular velocity (both in units of v_n, the
    latter times d/2), kinetic energy after/before, steps, and wall time (s; the
    fastest of `repeats` identical runs of the kernel)."""
    floor = case.endswith("floor")
    best = math.inf
    for _ in range(max(1, repeats)):
        sim, steps = _collision_sim(case, n, setup, phase)
        ke0 = sim.kinetic_energy()
        t0 = time.perf_counter()
        done = sim.advance(0, steps)
        best = min(best, time.perf_counter() - t0)
    extra = 0
    while _in_contact(sim, floor):                  # (never needed with 1.6 t_c; kept as a guard)
        done += sim.advance(done, 1)
        extra += 1
        if extra > 100 * steps:
            raise RuntimeError(f"{case}: contact did not end")
    vn = setup.normal_speed
    r = 0.5 * sim.material.diameter
    if floor:
        e_meas = sim.vel[0, 1] / vn
        vt = sim.vel[0, 0] / vn
        om = sim.omg[0, 2] * r / vn if sim.frictional else 0.0
    else:
        # along the normal at first contact (x), fixed in the lab: the free flight after the
        # contact, whose length depends on dt, does not enter
        e_meas = (sim.vel[1, 0] - sim.vel[0, 0]) / vn
        vt = sim.vel[1, 1] / vn
        om = sim.omg[1, 2] * r / vn if sim.frictional else 0.0
    return {"restitution": float(e_meas), "tangential_velocity": float(vt), "angular_velocity": float(om),
            "energy": float(sim.kinetic_energy() / ke0), "steps": int(done), "wall_time": float(best),
            "dt": float(sim.dt)}


def sliding_limit(case, setup: CollisionSetup):
    """Rigid-body result of an oblique sphere-floor impact that slides throughout
    (|T| = mu N over the whole normal impulse): dv_t = -mu (1 + e) v_n,
    d omega_z (d/2) = -(5/2) mu (1 + e) v_n; valid while v_t > (7/2) mu (1 + e) v_n.
    Returns (v_t, omega d/2) in units of v_n, or None where no such limit applies."""
    if case != "oblique_sphere_floor":
        return None
    e, mu = setup.restitution, setup.friction
    vt0 = setup.tangential_speed / setup.normal_speed
    if vt0 <= 3.5 * mu * (1 + e):
        return None
    return vt0 - mu * (1 + e), -2.5 * mu * (1 + e)


def convergence_order(dt, err, mask=None, floor=1e-13):
    """Slope of log(err) against log(dt) over the points in `mask` with err above the
    round-off floor; NaN with fewer than 3 points."""
    dt, err = np.asarray(dt, float), np.asarray(err, float)
    ok = np.isfinite(err) & (err > floor)
    if mask is not None:
        ok &= mask
    if ok.sum() < 3:
        return math.nan
    return float(np.polyfit(np.log(dt[ok]), np.log(err[ok]), 1)[0])


def dem_collisions(n_values, setup: CollisionSetup = CollisionSetup(), n_ref=3200, fit_n_min=20,
                   cases=CASES, repeats=3):
    """Work-precision of binary collisions: error(case, quantity, n), wall time, order."""
    n_values = np.asarray(sorted(set(int(v) for v in n_values)))
    nq = len(QUANTITIES)
    err = np.full((len(cases), nq, n_values.size), np.nan)
    wall = np.zeros((len(cases), n_values.size))
    steps = np.zeros((len(cases), n_values.size), dtype=np.int64)
    dts = np.zeros((len(cases), n_values.size))
    reference_kind = np.empty((len(cases), nq), dtype=object)
    ref_value = np.full((len(cases), nq), np.nan)
    rigid_dev = np.full((len(cases), nq), np.nan)
    e = setup.restitution
    for c, case in enumerate(cases):
        ref = collision_outcome(case, n_ref, setup, phase=0.5, repeats=1)
        head_on = case.startswith("head_on")
        for q, name in enumerate(QUANTITIES):
            if name == "restitution" and (head_on or case.endswith("floor")):
                reference_kind[c, q], ref_value[c, q] = "analytic", e
            elif name == "energy" and head_on:
                reference_kind[c, q], ref_value[c, q] = "analytic", e * e
            elif head_on:      # no tangential motion by symmetry
                reference_kind[c, q] = "none"
            else:
                reference_kind[c, q], ref_value[c, q] = f"fine_dt_n{n_ref}", ref[name]
        lim = sliding_limit(case, setup)
        if lim is not None:
            rigid_dev[c, 1] = ref["tangential_velocity"] - lim[0]
            rigid_dev[c, 2] = ref["angular_velocity"] - lim[1]
        for k, n in enumerate(n_values):
            worst = np.zeros(nq)
            for ph in setup.phases:
                out = collision_outcome(case, n, setup, phase=ph, repeats=repeats)
                for q, name in enumerate(QUANTITIES):
                    if reference_kind[c, q] != "none":
                        worst[q] = max(worst[q], abs(out[name] - ref_value[c, q]))
                wall[c, k] += out["wall_time"] / len(setup.phases)
                steps[c, k] = out["steps"]
                dts[c, k] = out["dt"]
            for q in range(nq):
                if reference_kind[c, q] != "none":
                    err[c, q, k] = worst[q]
    order = np.full((len(cases), nq), np.nan)
    for c in range(len(cases)):
        for q in range(nq):
            order[c, q] = convergence_order(1.0 / n_values, err[c, q], n_values >= fit_n_min)
    qnames = list(QUANTITIES)
    ds = xr.Dataset(
        {
            "error": (("case", "quantity", "n"), err,
                      {"units": "1", "long_name": "largest error over the entry phases",
                       "description": "; ".join(f"{k}: {v[1]}" for k, v in QUANTITIES.items())}),
            "wall_time": (("case", "n"), wall, {"units": "s", "long_name": "wall time of one collision run "
                                                "(kernel only, fastest of the repeats, mean over the phases)"}),
            "steps": (("case", "n"), steps, {"units": "1", "long_name": "integration steps of one run"}),
            "dt": (("case", "n"), dts, {"units": "s", "long_name": "time step"}),
            "order": (("case", "quantity"), order,
                      {"units": "1", "long_name": f"convergence order: slope of log error vs log dt for n >= {fit_n_min}"}),
            "reference": (("case", "quantity"), reference_kind.astype(str),
                          {"long_name": "what the error is measured against (analytic, fine_dt_n<N>, none)"}),
            "reference_value": (("case", "quantity"), ref_value, {"units": "1", "long_name": "reference value"}),
            "rigid_body_deviation": (("case", "quantity"), rigid_dev,
                                     {"units": "1", "long_name": "finest run minus the rigid-body sliding limit "
                                      "(model vs rigid body, not a discretisation error)"}),
        },
        coords={"case": list(cases), "quantity": qnames, "n": ("n", n_values, {"units": "1",
                "long_name": "steps per sphere-sphere collision time, dt = t_c / n"})},
        attrs={"title": "DEM binary collisions: error against dt and wall time",
               "restitution": e, "friction": setup.friction, "k1": setup.k1, "k1_units": "N/m",
               "normal_speed": setup.normal_speed, "tangential_speed": setup.tangential_speed,
               "n_ref": n_ref, "fit_n_min": fit_n_min, "gravity": 0.0,
               "note": "dt = t_c/n with t_c the sphere-sphere collision time for every case (as choose_dt); "
                       "force_dt is set so that n below the multi-contact stable bound can be measured"})
    return ds
