"""DEM work-precision on a small tapped bed (`dem_bed`): nu, floor load and overlap
against dt, beside the seed-to-seed spread."""
import math
import time

import numpy as np
import xarray as xr

from simcore.dem import DEMSimulation
from simcore.observables import observe
from simcore.rng import stage_rng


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
            "floor_load": (("seed", "n"), load, {"units": "1", "nondimensional_unit": "N m g", "long_name": "floor normal force over the weight at the end of the last tap"}),
            "floor_load_deviation": (("seed", "n"), load - load[:, -1:], {"units": "1", "nondimensional_unit": "N m g", "long_name": "floor_load(n) - floor_load(finest n)"}),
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
