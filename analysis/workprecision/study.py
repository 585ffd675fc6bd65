"""Work-precision: how the error of what the project reports trades against its cost.

Three studies (SPEC "Numerics the user asked for explicitly"), each returning a
tidy xarray Dataset (named dimensions, units, long names) that
`workflow/scripts/workprecision.py` writes as netCDF and CSV and plots:

- `dem_collisions`: binary collisions (head-on and oblique, sphere-sphere and
  sphere-floor) against dt = t_c/n.  Errors in the restitution, the
  post-collision tangential and angular velocity and the kinetic energy, the
  wall time per run and the convergence order fitted in the asymptotic range.
  References: the analytic value where the Walton-Braun law has one (a head-on
  collision has restitution exactly e and keeps e^2 of its kinetic energy; a
  sphere-floor impact keeps the normal restitution e at any angle); otherwise a
  run at a much finer dt (`n_ref`).  For the oblique sphere-floor impact the
  deviation of the finest run from the rigid-body *sliding* limit (Coulomb
  friction over the whole impulse) is reported too: a model-versus-rigid-body
  difference (the tangential spring needs a short micro-slip to build up), not a
  discretisation error.
- `dem_bed`: a small tapped bed, poured once per seed, then tapped from the
  same state at each n: ν after the taps, the floor load at the end and the
  largest overlap, against a run at the finest n, beside the seed-to-seed spread.
  A tapped bed is chaotic: one realization's ν does not converge with dt beyond
  the spread of the ensemble, so the criterion is on the ensemble-mean bias.
- `mc_settling`: ν after the pour settle and after a few lift taps against the
  termination tolerance, the check interval and the monitor (`nu`, the literal
  reference rule, and `nu_and_height`, the default), against a much stricter
  criterion run from the same seeds; and against the step-size rule (δ₀, adapt
  factor).  `mc_ensemble`: the standard error of ⟨ν⟩ and the population σ
  against the number of realizations M and the CPU time.

`defaults_check` states the criterion for the default n = 25 and checks it.
Everything here is plain computation on simcore objects; only `run_all` is
called by the workflow script.
"""
import math
import time
from dataclasses import dataclass

import numpy as np
import xarray as xr

from simcore import mc
from simcore.dem import DEMParams, DEMSimulation, Integrator, Material, collision_time
from simcore.observables import ObservationParams, observe
from simcore.packings import random_placement
from simcore.rng import stage_rng

QUANTITIES = {
    # name: (units, long name)
    "restitution": ("1", "|e_meas - e_ref|, normal coefficient of restitution"),
    "tangential_velocity": ("1", "|v_t - v_t,ref| / v_n, post-collision tangential velocity of the centre(s)"),
    "angular_velocity": ("1", "|omega - omega_ref| (d/2) / v_n, post-collision angular velocity"),
    "energy": ("1", "|E_after/E_before - ref|, kinetic energy kept by the collision"),
}
CASES = ("head_on_sphere_sphere", "head_on_sphere_floor", "oblique_sphere_sphere", "oblique_sphere_floor")


# --- DEM binary collisions -------------------------------------------------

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


# --- DEM: a small tapped bed ----------------------------------------------

def _dem_bed_params(scene, n_coll, initial="poured"):
    """DEMParams of a validated DEM scene with dt = t_c / n_coll."""
    import dataclasses
    from analysis.config.build import dem_params
    p = dem_params(scene)
    ig = dataclasses.replace(p.integrator, dt=None, steps_per_collision=float(n_coll))
    return dataclasses.replace(p, integrator=ig, initial=initial,
                               settle_initial=False if initial == "given" else p.settle_initial)


def dem_bed(scene, n_values, seeds=(0, 1, 2), taps=2, n_pour=25):
    """Tapped-bed work-precision.  Each seed is poured once (at n_pour); every n then
    taps that same poured bed `taps` times.  Returns nu, floor load, largest overlap and
    wall time per (seed, n), their deviation from the finest n, and the seed spread."""
    from analysis.config.build import observation_params
    n_values = np.asarray(sorted(set(int(v) for v in n_values)))
    obs = observation_params(scene)
    nu = np.full((len(seeds), n_values.size), np.nan)
    load = np.full_like(nu, np.nan)
    overlap = np.full_like(nu, np.nan)
    wall = np.zeros_like(nu)
    steps = np.zeros(nu.shape, dtype=np.int64)
    nu0 = np.full(len(seeds), np.nan)
    pour_wall = np.zeros(len(seeds))
    for s, seed in enumerate(seeds):
        t0 = time.perf_counter()
        pour = DEMSimulation(_dem_bed_params(scene, n_pour), observation=obs)
        pour.prepare(stage_rng(seed, 0))
        poured = pour.positions_in_d()
        pour_wall[s] = time.perf_counter() - t0
        nu0[s] = observe(poured, obs)["nu"]
        for k, n in enumerate(n_values):
            sim = DEMSimulation(_dem_bed_params(scene, n, "given"), positions_in_d=poured, observation=obs)
            sim.prepare(None)
            t0 = time.perf_counter()
            for tap in range(1, taps + 1):
                diag = sim.tap(tap)
                steps[s, k] += diag["dem_steps"]
                overlap[s, k] = max(np.nan_to_num(overlap[s, k]), diag["dem_max_overlap"])
            wall[s, k] = time.perf_counter() - t0
            nu[s, k] = observe(sim.positions_in_d(), obs)["nu"]
            load[s, k] = diag["dem_floor_load"]
    dev = nu - nu[:, -1:]
    m = len(seeds)
    spread = nu.std(axis=0, ddof=1) if m > 1 else np.full(n_values.size, np.nan)
    bias = dev.mean(axis=0)
    bias_se = dev.std(axis=0, ddof=1) / math.sqrt(m) if m > 1 else np.full(n_values.size, np.nan)
    ds = xr.Dataset(
        {
            "nu": (("seed", "n"), nu, {"units": "1", "long_name": f"bulk solids fraction after {taps} taps"}),
            "nu_poured": (("seed",), nu0, {"units": "1", "long_name": "bulk solids fraction of the common poured bed"}),
            "nu_deviation": (("seed", "n"), dev, {"units": "1", "long_name": "nu(n) - nu(finest n), same seed and poured bed"}),
            "nu_bias": (("n",), bias, {"units": "1", "long_name": "mean over seeds of nu(n) - nu(finest n)"}),
            "nu_bias_se": (("n",), bias_se, {"units": "1", "long_name": "standard error of nu_bias over seeds"}),
            "nu_spread": (("n",), spread, {"units": "1", "long_name": "seed-to-seed standard deviation of nu (ddof=1)"}),
            "floor_load": (("seed", "n"), load, {"units": "N m g", "long_name": "floor normal force over the weight at the end of the last tap"}),
            "floor_load_deviation": (("seed", "n"), load - load[:, -1:], {"units": "N m g", "long_name": "floor_load(n) - floor_load(finest n)"}),
            "max_overlap": (("seed", "n"), overlap, {"units": "d", "long_name": "largest overlap of any contact during the taps"}),
            "max_overlap_deviation": (("seed", "n"), overlap - overlap[:, -1:], {"units": "d", "long_name": "max_overlap(n) - max_overlap(finest n)"}),
            "wall_time": (("seed", "n"), wall, {"units": "s", "long_name": f"wall time of the {taps} taps"}),
            "steps": (("seed", "n"), steps, {"units": "1", "long_name": f"integration steps of the {taps} taps"}),
            "pour_wall_time": (("seed",), pour_wall, {"units": "s", "long_name": "wall time of the common pour"}),
        },
        coords={"seed": list(seeds), "n": ("n", n_values, {"units": "1", "long_name": "dt = t_c / n"})},
        attrs={"title": "DEM tapped bed: deviation from the finest dt against wall time",
               "n_particles": scene["n_particles"], "lx": scene["box"]["lx"], "lz": scene["box"]["lz"],
               "taps": taps, "n_pour": n_pour, "n_ref": int(n_values[-1]),
               "k1": scene["material"]["k1"], "friction": scene["material"]["friction"],
               "note": "a tapped bed is chaotic: one realization's nu at two dt differs by up to the "
                       "ensemble spread; the dt bias that matters is the mean over seeds (nu_bias)"})
    return ds


# --- MC settling -------------------------------------------------------------

REFERENCE_CRITERION = {"tolerance": 1e-3, "check_interval_per_particle": 1e6 / 3456, "consecutive": 2}


def mc_scene_parts(scene):
    """(n, observation params, base SettleParams, pour delta0, gamma) of a validated MC lift scene."""
    from analysis.config.build import observation_params, settle_params
    return (scene["n_particles"], observation_params(scene), settle_params(scene),
            scene["pour"]["delta0"], scene["tap"]["gamma"])


def mc_run(n, obs, settle: mc.SettleParams, pour_delta0, gamma, seed, taps):
    """Pour (random placement, settle from pour_delta0) and `taps` lift taps, each
    settled with `settle`; the streams are those of a realization (stage_rng(seed, k)).
    Returns nu after the pour and after each tap, steps, budget flags and wall time."""
    import dataclasses
    t0 = time.perf_counter()
    rng = stage_rng(seed, 0)
    pos = random_placement(n, obs.lx, obs.lz, rng, 0.3)
    pour = dataclasses.replace(settle, delta0=pour_delta0, delta_min=min(settle.delta_min, pour_delta0))
    res = mc.settle(pos, pour, obs, rng)
    nus = [observe(pos, obs)["nu"]]
    steps, budget = [res.steps], [res.budget_hit]
    for k in range(1, taps + 1):
        mc.tap_lift(pos, gamma)
        res = mc.settle(pos, settle, obs, stage_rng(seed, k))
        nus.append(observe(pos, obs)["nu"])
        steps.append(res.steps)
        budget.append(res.budget_hit)
    return {"nu": np.array(nus), "steps": np.array(steps), "budget_hit": np.array(budget),
            "wall_time": time.perf_counter() - t0}


def _criterion(base, n, tolerance, check_per_particle, consecutive, monitor, **other):
    import dataclasses
    return dataclasses.replace(base, tolerance=float(tolerance), consecutive=int(consecutive), monitor=monitor,
                               check_interval=max(1, int(round(check_per_particle * n))), **other)


def mc_settling(scene, tolerances, check_intervals_per_particle, seeds, taps=3,
                monitors=("nu", "nu_and_height"), strict=None):
    """nu after the pour and after `taps` taps against the termination criterion, and
    its bias against a strict criterion run from the same seeds (paired by seed).

    strict: dict(tolerance, check_per_particle, consecutive) of the reference
    against which the bias is measured (default 1e-5, the reference interval, 4 checks;
    monitor nu_and_height).  A strict settle that reaches the step budget is flagged."""
    n, obs, base, pour_d0, gamma = mc_scene_parts(scene)
    strict = {"tolerance": 1e-5, "check_per_particle": REFERENCE_CRITERION["check_interval_per_particle"],
              "consecutive": 4, **(strict or {})}
    stage = np.arange(taps + 1)
    shape = (len(monitors), len(tolerances), len(check_intervals_per_particle), len(seeds))
    nu = np.full(shape + (taps + 1,), np.nan)
    steps = np.zeros(shape + (taps + 1,), dtype=np.int64)
    hit = np.zeros(shape + (taps + 1,), dtype=np.int8)
    wall = np.zeros(shape)
    nu_s = np.full((len(seeds), taps + 1), np.nan)
    steps_s = np.zeros((len(seeds), taps + 1), dtype=np.int64)
    hit_s = np.zeros((len(seeds), taps + 1), dtype=np.int8)
    wall_s = np.zeros(len(seeds))
    for s, seed in enumerate(seeds):
        r = mc_run(n, obs, _criterion(base, n, monitor="nu_and_height", **strict), pour_d0, gamma, seed, taps)
        nu_s[s], steps_s[s], hit_s[s], wall_s[s] = r["nu"], r["steps"], r["budget_hit"], r["wall_time"]
        for a, mon in enumerate(monitors):
            for b, tol in enumerate(tolerances):
                for c, kpp in enumerate(check_intervals_per_particle):
                    r = mc_run(n, obs, _criterion(base, n, tol, kpp, 2, mon), pour_d0, gamma, seed, taps)
                    nu[a, b, c, s], steps[a, b, c, s], hit[a, b, c, s] = r["nu"], r["steps"], r["budget_hit"]
                    wall[a, b, c, s] = r["wall_time"]
    bias = nu - nu_s[None, None, None]
    m = len(seeds)
    dims = ("monitor", "tolerance", "check_interval", "seed")
    ds = xr.Dataset(
        {
            "nu": (dims + ("stage",), nu, {"units": "1", "long_name": "bulk solids fraction (stage 0: after the pour)"}),
            "steps": (dims + ("stage",), steps, {"units": "1", "long_name": "trial moves of the settle"}),
            "budget_hit": (dims + ("stage",), hit, {"units": "1", "long_name": "1 if the settle stopped at its budget"}),
            "wall_time": (dims, wall, {"units": "s", "long_name": "wall time of the pour and the taps"}),
            "nu_strict": (("seed", "stage"), nu_s, {"units": "1", "long_name": "nu with the strict criterion"}),
            "steps_strict": (("seed", "stage"), steps_s, {"units": "1", "long_name": "trial moves, strict criterion"}),
            "budget_hit_strict": (("seed", "stage"), hit_s, {"units": "1", "long_name": "strict settle stopped at its budget"}),
            "wall_time_strict": (("seed",), wall_s, {"units": "s", "long_name": "wall time, strict criterion"}),
            "bias": (dims[:-1] + ("stage",), bias.mean(axis=3),
                     {"units": "1", "long_name": "mean over seeds of nu - nu_strict (same seed)"}),
            "bias_se": (dims[:-1] + ("stage",), bias.std(axis=3, ddof=1) / math.sqrt(m) if m > 1
                        else np.full(bias.shape[:3] + (taps + 1,), np.nan),
                        {"units": "1", "long_name": "standard error of the bias over seeds"}),
        },
        coords={"monitor": list(monitors),
                "tolerance": ("tolerance", np.asarray(tolerances, float), {"units": "1", "long_name": "termination tolerance on |Δν| per check"}),
                "check_interval": ("check_interval", np.asarray(check_intervals_per_particle, float),
                                   {"units": "steps per particle", "long_name": "check interval K / N (reference 10^6/3456 = 289.4)"}),
                "seed": list(seeds), "stage": ("stage", stage, {"long_name": "0 = after the pour, k = after tap k"})},
        attrs={"title": "MC settle termination: nu against the criterion, bias against a strict one",
               "n_particles": n, "lx": obs.lx, "lz": obs.lz, "gamma": gamma, "consecutive": 2,
               "strict_tolerance": strict["tolerance"], "strict_consecutive": strict["consecutive"],
               "strict_check_interval_per_particle": strict["check_per_particle"],
               "strict_monitor": "nu_and_height", "max_steps": base.max_steps})
    return ds


def mc_step_rule(scene, delta0_values, adapt_factors, seeds, taps=3):
    """nu and wall time against the step-size rule (delta0 of the tap settles, adapt factor),
    with the scene's (reference) termination criterion."""
    import dataclasses
    n, obs, base, pour_d0, gamma = mc_scene_parts(scene)
    shape = (len(delta0_values), len(adapt_factors), len(seeds))
    nu = np.full(shape + (taps + 1,), np.nan)
    steps = np.zeros(shape + (taps + 1,), dtype=np.int64)
    wall = np.zeros(shape)
    for a, d0 in enumerate(delta0_values):
        for b, fac in enumerate(adapt_factors):
            st = dataclasses.replace(base, delta0=float(d0), delta_min=min(base.delta_min, float(d0)),
                                     adapt_factor=float(fac))
            for s, seed in enumerate(seeds):
                r = mc_run(n, obs, st, pour_d0, gamma, seed, taps)
                nu[a, b, s], steps[a, b, s], wall[a, b, s] = r["nu"], r["steps"], r["wall_time"]
    m = len(seeds)
    return xr.Dataset(
        {
            "nu": (("delta0", "adapt_factor", "seed", "stage"), nu, {"units": "1", "long_name": "bulk solids fraction"}),
            "nu_mean": (("delta0", "adapt_factor", "stage"), nu.mean(axis=2), {"units": "1", "long_name": "mean over seeds"}),
            "nu_se": (("delta0", "adapt_factor", "stage"), nu.std(axis=2, ddof=1) / math.sqrt(m) if m > 1
                      else np.full(shape[:2] + (taps + 1,), np.nan), {"units": "1", "long_name": "standard error over seeds"}),
            "steps": (("delta0", "adapt_factor", "seed", "stage"), steps, {"units": "1", "long_name": "trial moves of the settle"}),
            "wall_time": (("delta0", "adapt_factor", "seed"), wall, {"units": "s", "long_name": "wall time of the pour and the taps"}),
        },
        coords={"delta0": ("delta0", np.asarray(delta0_values, float), {"units": "d", "long_name": "initial step size of a tap settle"}),
                "adapt_factor": ("adapt_factor", np.asarray(adapt_factors, float), {"units": "1", "long_name": "step-size shrink factor"}),
                "seed": list(seeds), "stage": ("stage", np.arange(taps + 1), {"long_name": "0 = after the pour, k = after tap k"})},
        attrs={"title": "MC step-size rule: nu and cost", "n_particles": n, "gamma": gamma,
               "note": "the pour keeps its own delta0 (pour.delta0); the adapt factor applies to the pour too"})


def mc_ensemble(scene, seeds, taps=3, subsets=200, threshold=1e-3, rng_seed=12345):
    """Standard error of <nu> and the population sigma against the number of realizations
    M and their total CPU time, from `seeds` realizations with the scene's criterion.

    For every M, `subsets` random subsets of M seeds give the mean population sigma
    (sqrt((1/M) sum (nu_k - <nu>)^2), as in the reference), the mean standard error
    s/sqrt(M) (s with ddof = 1) and the fraction of subsets passing sigma < threshold."""
    n, obs, base, pour_d0, gamma = mc_scene_parts(scene)
    runs = [mc_run(n, obs, base, pour_d0, gamma, seed, taps) for seed in seeds]
    nu = np.array([r["nu"] for r in runs])                 # (seed, stage)
    wall = np.array([r["wall_time"] for r in runs])
    ms = np.arange(2, len(seeds) + 1)
    gen = np.random.default_rng(rng_seed)
    sig = np.zeros((ms.size, taps + 1))
    se = np.zeros_like(sig)
    passing = np.zeros_like(sig)
    cpu = np.zeros(ms.size)
    for a, m in enumerate(ms):
        for _ in range(subsets):
            pick = gen.choice(len(seeds), size=m, replace=False)
            sub = nu[pick]
            sp = sub.std(axis=0, ddof=0)
            sig[a] += sp / subsets
            se[a] += sub.std(axis=0, ddof=1) / math.sqrt(m) / subsets
            passing[a] += (sp < threshold) / subsets
        cpu[a] = wall.mean() * m
    s_all = nu.std(axis=0, ddof=1)
    # sigma < threshold decided at 2 standard errors of sigma (relative error 1/sqrt(2(M-1))):
    with np.errstate(divide="ignore", invalid="ignore"):
        r = s_all / np.abs(threshold - s_all)
        m_needed = np.where(s_all < threshold, np.ceil(1 + 2 * r ** 2), np.inf)
    return xr.Dataset(
        {
            "nu": (("seed", "stage"), nu, {"units": "1", "long_name": "bulk solids fraction"}),
            "wall_time": (("seed",), wall, {"units": "s", "long_name": "wall time of one realization"}),
            "sigma": (("M", "stage"), sig, {"units": "1", "long_name": "population standard deviation over M seeds (mean over subsets)"}),
            "standard_error": (("M", "stage"), se, {"units": "1", "long_name": "standard error of <nu>, s/sqrt(M) (mean over subsets)"}),
            "sigma_test_pass": (("M", "stage"), passing, {"units": "1", "long_name": f"fraction of M-subsets with sigma < {threshold}"}),
            "cpu_time": (("M",), cpu, {"units": "s", "long_name": "CPU time of M realizations (one core each)"}),
            "spread": (("stage",), s_all, {"units": "1", "long_name": "seed-to-seed standard deviation of nu, all seeds (ddof=1)"}),
            "m_needed": (("stage",), m_needed, {"units": "1", "long_name": "realizations for the sigma < threshold test to be decided "
                                                "at 2 standard errors of sigma (inf: the spread itself exceeds the threshold)"}),
        },
        coords={"M": ("M", ms, {"long_name": "number of realizations"}), "seed": list(seeds),
                "stage": ("stage", np.arange(taps + 1), {"long_name": "0 = after the pour, k = after tap k"})},
        attrs={"title": "MC ensembles: standard error against realizations and CPU time",
               "n_particles": n, "gamma": gamma, "threshold": threshold,
               "note": "sigma estimates the seed-to-seed spread of nu, a property of the bed (it scales like "
                       "1/sqrt(spheres in the region)), not the error of <nu>: it does not shrink with M, and the "
                       "population form is biased low by sqrt((M-1)/M) for small M.  The error of <nu> is the "
                       "standard error s/sqrt(M)."})


# --- the criterion for the default n, and the whole study ---------------------

def defaults_check(collisions: xr.Dataset, bed: xr.Dataset = None, restitution_tol=1e-3, default_n=25,
                   ensemble_size=20):
    """The criterion that justifies the default dt = t_c/n, checked on the measurements.

    (a) every head-on restitution error (sphere-sphere and sphere-floor, worst entry
        phase) is below restitution_tol;
    (b) the tapped bed's ensemble-mean dt bias |<nu(n)> - <nu(n_ref)>| is below the
        standard error of <nu> of a production ensemble of `ensemble_size` seeds
        (spread / sqrt(ensemble_size)), where the bed study includes n.
    Returns a one-row-per-n Dataset with the two tests, and the attribute
    `least_n_meeting` (smallest measured n meeting both, NaN if none)."""
    n = collisions.n.values
    head = [c for c in collisions.case.values if c.startswith("head_on")]
    rest = collisions.error.sel(case=head, quantity="restitution").max("case").values
    ok_a = rest < restitution_tol
    ok_b = np.ones(n.size, bool)
    bias = np.full(n.size, np.nan)
    limit = np.full(n.size, np.nan)
    if bed is not None:
        spread = float(bed.nu_spread.isel(n=-1)) if bed.seed.size > 1 else math.nan
        for k, v in enumerate(n):
            if v in bed.n.values:
                bias[k] = float(bed.nu_bias.sel(n=v))
                limit[k] = spread / math.sqrt(ensemble_size)
                ok_b[k] = abs(bias[k]) < limit[k] if np.isfinite(limit[k]) else True
            elif v < bed.n.values.min():
                ok_b[k] = False          # not measured below the coarsest bed run: not accepted
    both = ok_a & ok_b
    least = float(n[both].min()) if both.any() else math.nan
    # the criterion needs (a) at every n >= the chosen one, not just at it
    monotone = np.array([ok_a[k:].all() for k in range(n.size)]) & ok_b
    least_mono = float(n[monotone].min()) if monotone.any() else math.nan
    return xr.Dataset(
        {"restitution_error": ("n", rest, {"units": "1", "long_name": "largest head-on restitution error"}),
         "restitution_ok": ("n", ok_a.astype(np.int8), {"units": "1", "long_name": f"restitution error < {restitution_tol}"}),
         "bed_bias": ("n", bias, {"units": "1", "long_name": "ensemble-mean nu bias against the finest n"}),
         "bed_bias_limit": ("n", limit, {"units": "1", "long_name": f"standard error of <nu> for {ensemble_size} seeds"}),
         "bed_ok": ("n", ok_b.astype(np.int8), {"units": "1", "long_name": "|bias| below the ensemble standard error"}),
         "wall_time": ("n", collisions.wall_time.mean("case").values, {"units": "s", "long_name": "mean collision wall time"})},
        coords={"n": ("n", n, {"long_name": "dt = t_c / n"})},
        attrs={"criterion": f"(a) head-on restitution error < {restitution_tol} at this n and every finer one; "
                            f"(b) tapped-bed mean nu bias < spread/sqrt({ensemble_size})",
               "default_n": default_n, "least_n_meeting": least_mono,
               "least_n_meeting_pointwise": least,
               "default_meets": int(default_n in n and bool(monotone[list(n).index(default_n)]))})


def _loglog(ax, x, y, label, marker="o"):
    ok = np.isfinite(x) & np.isfinite(y) & (y > 0)
    ax.loglog(np.asarray(x)[ok], np.asarray(y)[ok], marker=marker, ms=3, label=label)


def plot_collisions(ds, path, default_n=25):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for case in ds.case.values:
        for q in ds.quantity.values:
            y = ds.error.sel(case=case, quantity=q).values
            if not np.isfinite(y).any():
                continue
            lab = f"{case.replace('_', ' ')}: {q.replace('_', ' ')} (p={float(ds.order.sel(case=case, quantity=q)):.2f})"
            _loglog(axes[0], 1.0 / ds.n.values, y, lab)
            _loglog(axes[1], ds.wall_time.sel(case=case).values, y, None)
    x = 1.0 / ds.n.values
    axes[0].loglog(x, 0.3 * x ** 2, "k--", lw=1, label="slope 2")
    axes[0].axvline(1.0 / default_n, color="grey", lw=0.8)
    axes[0].set_xlabel(r"time step $\Delta t / t_c = 1/n$")
    axes[1].set_xlabel(r"wall time per collision run $t_\mathrm{wall}$ (s)")
    for ax in axes:
        ax.set_ylabel(r"error $|q - q_\mathrm{ref}|$ (dimensionless)")
        ax.axhline(1e-3, color="grey", lw=0.8, ls=":")
    axes[0].legend(fontsize=5.5, ncol=1)
    fig.suptitle("DEM binary collisions: error against time step and wall time")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_bed(ds, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.5))
    w = ds.wall_time.mean("seed").values
    coarse = slice(0, -1)
    _loglog(ax, w[coarse], np.abs(ds.nu_deviation).mean("seed").values[coarse], r"$\overline{|\nu(n)-\nu(n_\mathrm{ref})|}$ per seed")
    _loglog(ax, w[coarse], np.abs(ds.nu_bias.values[coarse]), r"$|\langle\nu(n)\rangle-\langle\nu(n_\mathrm{ref})\rangle|$")
    _loglog(ax, w[coarse], np.abs(ds.floor_load_deviation).mean("seed").values[coarse], r"$|F_\mathrm{floor}-F_\mathrm{ref}|/Nmg$")
    _loglog(ax, w[coarse], np.abs(ds.max_overlap_deviation).mean("seed").values[coarse], r"$|\alpha_\mathrm{max}-\alpha_\mathrm{max,ref}|/d$")
    if np.isfinite(ds.nu_spread.values[-1]):
        ax.axhline(float(ds.nu_spread[-1]), color="grey", ls=":", label=r"seed spread of $\nu$")
    for k, n in enumerate(ds.n.values[coarse]):
        ax.annotate(f"n={n}", (w[k], float(np.abs(ds.nu_deviation).mean("seed")[k])), fontsize=6)
    ax.set_xlabel(r"wall time of the taps $t_\mathrm{wall}$ (s)")
    ax.set_ylabel("deviation from the finest $\\Delta t$ (dimensionless)")
    ax.set_title(f"DEM tapped bed, N = {ds.attrs['n_particles']}, {ds.attrs['taps']} taps")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_mc(settling, step_rule, ensemble, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    last = settling.stage.values[-1]
    for mon in settling.monitor.values:
        for kpp in settling.check_interval.values:
            sel = dict(monitor=mon, check_interval=kpp)
            w = settling.wall_time.sel(**sel).mean("seed").values
            for st, mk in ((0, "s"), (last, "o")):
                b = np.abs(settling.bias.sel(stage=st, **sel).values)
                _loglog(ax, w, b, f"{mon}, K/N={kpp:.4g}, {'pour' if st == 0 else f'tap {st}'}", mk)
    ax.set_xlabel(r"wall time of pour + taps $t_\mathrm{wall}$ (s)")
    ax.set_ylabel(r"bias $|\langle\nu-\nu_\mathrm{strict}\rangle|$")
    ax.set_title("MC settle criterion (points: tolerances)")
    ax.legend(fontsize=5)
    ax = axes[1]
    for fac in step_rule.adapt_factor.values:
        w = step_rule.wall_time.sel(adapt_factor=fac).mean("seed").values
        y = step_rule.nu_mean.sel(adapt_factor=fac, stage=step_rule.stage.values[-1]).values
        e = step_rule.nu_se.sel(adapt_factor=fac, stage=step_rule.stage.values[-1]).values
        ax.errorbar(w, y, yerr=e, marker="o", ms=3, capsize=2, label=f"adapt factor {fac:g}")
    ax.set_xscale("log")
    ax.set_xlabel(r"wall time $t_\mathrm{wall}$ (s)")
    ax.set_ylabel(r"$\langle\nu\rangle$ after the last tap")
    ax.set_title(r"MC step-size rule (points: $\delta_0$)")
    ax.legend(fontsize=7)
    ax = axes[2]
    st = ensemble.stage.values[-1]
    _loglog(ax, ensemble.cpu_time.values, ensemble.standard_error.sel(stage=st).values, r"standard error $s/\sqrt{M}$")
    _loglog(ax, ensemble.cpu_time.values, ensemble.sigma.sel(stage=st).values, r"population $\sigma$")
    ax.axhline(ensemble.attrs["threshold"], color="grey", ls=":", label=r"$\sigma$ test threshold")
    ax.set_xlabel(r"total CPU time of $M$ realizations (s)")
    ax.set_ylabel(r"$\sigma_{\langle\nu\rangle}$, $\sigma$")
    ax.set_title("MC ensemble")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def to_csv(ds: xr.Dataset, path):
    """A tidy (long) CSV: one row per coordinate combination of the variables that share
    the dataset's largest set of dims; the other variables are broadcast."""
    ds.to_dataframe().reset_index().to_csv(path, index=False)


def run_all(cfg: dict, load_scene):
    """Run the studies of a `workprecision:` config section.  `load_scene(path, overrides)`
    returns a validated scene.  Returns {name: Dataset}."""
    out = {}
    c = cfg["collisions"]
    setup = CollisionSetup(restitution=c.get("restitution", 0.9), friction=c.get("friction", 0.1),
                           k1=c.get("k1", 1.0e6), normal_speed=c.get("normal_speed", 0.5),
                           tangential_speed=c.get("tangential_speed", 1.0),
                           phases=tuple((np.arange(c.get("phases", 12)) + 0.5) / c.get("phases", 12)))
    out["dem_collisions"] = dem_collisions(c["n_values"], setup, n_ref=c.get("n_ref", 3200),
                                           fit_n_min=c.get("fit_n_min", 50), repeats=c.get("repeats", 3))
    b = cfg["bed"]
    bed_scene = load_scene(b["scene"], [f"{k}={v}" for k, v in b.get("set", {}).items()])
    out["dem_bed"] = dem_bed(bed_scene, b["n_values"], seeds=tuple(b["seeds"]), taps=b.get("taps", 2),
                             n_pour=b.get("n_pour", 25))
    out["dem_default"] = defaults_check(out["dem_collisions"], out["dem_bed"],
                                        restitution_tol=cfg.get("restitution_tolerance", 1e-3),
                                        default_n=cfg.get("default_n", 25),
                                        ensemble_size=cfg.get("ensemble_size", 20))
    m = cfg["mc"]
    mc_scene = load_scene(m["scene"], [f"{k}={v}" for k, v in m.get("set", {}).items()])
    out["mc_settling"] = mc_settling(mc_scene, m["tolerances"], m["check_intervals_per_particle"],
                                     seeds=tuple(m["seeds"]), taps=m.get("taps", 3),
                                     strict=m.get("strict"))
    out["mc_step_rule"] = mc_step_rule(mc_scene, m["delta0_values"], m["adapt_factors"],
                                       seeds=tuple(m["seeds"]), taps=m.get("taps", 3))
    e = cfg["ensemble"]
    ens_scene = load_scene(e.get("scene", m["scene"]), [f"{k}={v}" for k, v in e.get("set", m.get("set", {})).items()])
    out["mc_ensemble"] = mc_ensemble(ens_scene, range(e["realizations"]), taps=e.get("taps", 3),
                                     threshold=e.get("threshold", 1e-3))
    return out


TABLES = ("dem_collisions", "dem_bed", "dem_default", "mc_settling", "mc_step_rule", "mc_ensemble")
FIGURES = ("dem_collisions", "dem_bed", "mc")


def output_paths(outdir):
    """Every file `write_outputs` writes under outdir: {table}.nc and {table}.csv for each
    of TABLES, {figure}.png for each of FIGURES, and summary.yaml (written last)."""
    from pathlib import Path
    outdir = Path(outdir)
    paths = [outdir / f"{t}.{ext}" for t in TABLES for ext in ("nc", "csv")]
    paths += [outdir / f"{f}.png" for f in FIGURES]
    return paths + [outdir / "summary.yaml"]


def summary(res):
    """The headline numbers: convergence orders, the default n's error and cost, the MC bias."""
    col, dflt = res["dem_collisions"], res["dem_default"]
    n0 = int(dflt.attrs["default_n"])
    out = {"collision_orders": {str(c): {str(q): round(float(col.order.sel(case=c, quantity=q)), 3)
                                         for q in col.quantity.values
                                         if np.isfinite(col.order.sel(case=c, quantity=q))}
                                for c in col.case.values},
           "criterion": str(dflt.attrs["criterion"]), "least_n_meeting": float(dflt.attrs["least_n_meeting"]),
           "default_n": n0, "default_meets": bool(dflt.attrs["default_meets"])}
    if n0 in col.n.values:
        out["default_errors"] = {str(c): {str(q): float(col.error.sel(case=c, quantity=q, n=n0))
                                          for q in col.quantity.values
                                          if np.isfinite(col.error.sel(case=c, quantity=q, n=n0))}
                                 for c in col.case.values}
        out["default_collision_wall_time_s"] = float(col.wall_time.sel(n=n0).mean())
    bed = res["dem_bed"]
    if n0 in bed.n.values:
        out["bed"] = {"nu_bias": float(bed.nu_bias.sel(n=n0)), "nu_bias_se": float(bed.nu_bias_se.sel(n=n0)),
                      "nu_spread": float(bed.nu_spread.isel(n=-1)),
                      "wall_time_s": float(bed.wall_time.sel(n=n0).mean()),
                      "wall_time_ref_s": float(bed.wall_time.isel(n=-1).mean())}
    st = res["mc_settling"]
    ref_k = st.check_interval.values[np.argmin(np.abs(st.check_interval.values - 1e6 / 3456))]
    near = st.sel(check_interval=ref_k).isel(tolerance=int(np.argmin(np.abs(np.log(st.tolerance.values / 1e-3)))))
    out["mc_reference_criterion_bias"] = {
        str(mon): {("pour" if s == 0 else f"tap {s}"):
                   [float(near.bias.sel(monitor=mon, stage=s)), float(near.bias_se.sel(monitor=mon, stage=s))]
                   for s in st.stage.values}
        for mon in st.monitor.values}
    out["mc_strict_budget_hits"] = int(st.budget_hit_strict.sum())
    ens = res["mc_ensemble"]
    out["mc_ensemble"] = {"spread_last_tap": float(ens.spread[-1]), "m_needed": float(ens.m_needed[-1]),
                          "standard_error_at_max_M": float(ens.standard_error.isel(M=-1, stage=-1))}
    return out


def write_outputs(res, outdir):
    """Write every table (netCDF + CSV) and figure under outdir, then summary.yaml; each
    file under a temporary name first, so an interrupted run leaves nothing that looks complete."""
    from pathlib import Path
    import yaml
    from analysis.store.files import atomic, write_atomic, write_text_atomic
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    for name in TABLES:
        write_atomic(res[name], outdir / f"{name}.nc")
        atomic(outdir / f"{name}.csv", lambda p, ds=res[name]: to_csv(ds, p))
    atomic(outdir / "dem_collisions.png", lambda p: plot_collisions(res["dem_collisions"], p,
                                                                      res["dem_default"].attrs["default_n"]))
    atomic(outdir / "dem_bed.png", lambda p: plot_bed(res["dem_bed"], p))
    atomic(outdir / "mc.png", lambda p: plot_mc(res["mc_settling"], res["mc_step_rule"], res["mc_ensemble"], p))
    text = yaml.safe_dump(summary(res), sort_keys=False)
    write_text_atomic(outdir / "summary.yaml", text)
