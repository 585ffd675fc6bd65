"""MC work-precision: the settle criterion (`mc_settling`), the step-size rule
(`mc_step_rule`) and the ensemble size (`mc_ensemble`)."""
import math
import time

import numpy as np
import xarray as xr

from simcore import mc
from simcore.observables import observe
from simcore.packings import random_placement
from simcore.rng import stage_rng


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
                                   {"units": "1", "long_name": "check interval K / N in steps per particle (reference 10^6/3456 = 289.4)"}),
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
