"""What a sweep will cost before it runs, from measured throughput.

MC: a settle costs steps, and steps per particle are nearly independent of N
(the check interval and the step-size schedule scale with N): on the 3456
reference bed a pour took about 8000 and a gamma = 0.25 tap about 5500 trial
moves per particle, at about 9.5e6 trial moves per second
(benchmarks/mc_throughput.py).  DEM: (motion + relaxation time) / dt steps
per tap at the particle-steps rate of benchmarks/dem_throughput.py.  When the
catalog already holds complete realizations of the same model and N, their
measured wall time per tap is used instead.
"""
import math
from pathlib import Path

import pandas as pd

MC_TRIALS_PER_SECOND = 9.5e6
MC_STEPS_PER_PARTICLE = {"pour": 8000.0, "tap": 5500.0}
DEM_PARTICLE_STEPS_PER_SECOND = 8.0e6   # reference scene, mu = 0.1: pour 8.3e6, taps 8.6e6 (7.6e6 at rest)
DEM_POUR_SECONDS = 1.5          # simulated time of a pour, s


def realization_seconds(scene, taps):
    """Estimated wall time (s, one core) of one realization of a validated scene."""
    n = scene["n_particles"]
    if scene["model"] == "mc":
        pour = MC_STEPS_PER_PARTICLE["pour"] * n if scene["initial"]["state"] == "poured" else 0.0
        return (pour + MC_STEPS_PER_PARTICLE["tap"] * n * taps) / MC_TRIALS_PER_SECOND
    from simcore.dem.params import choose_dt
    from analysis.config.build import dem_params
    p = dem_params(scene)
    dt = choose_dt(p.material, p.integrator)
    drv = scene["drive"]
    motion = drv["duration"] if drv["mode"] == "vibration" else 0.5 / drv["frequency"]
    relax = drv["relax_time"] if drv.get("relax_ke_threshold") is None else drv["relax_max"]
    steps = (DEM_POUR_SECONDS if scene["initial"]["state"] == "poured" else 0.0) / dt + taps * (motion + relax) / dt
    return steps * n / DEM_PARTICLE_STEPS_PER_SECOND


def measured_seconds_per_tap(db, model, n):
    """Median measured wall time per tap of complete realizations of (model, N), or None."""
    if not db or not Path(db).exists():
        return None
    from analysis.store.catalog import Catalog
    df = Catalog(db).realizations(model=model, status="complete", where={"n_particles": n})
    df = df[df["taps_done"] > 0]
    if not len(df):
        return None
    return float((df["wall_time"] / (df["taps_done"] + 1)).median())


def plan(config_path, db=None):
    from analysis.config.sweep import load_config
    _, sweeps = load_config(config_path)
    rows = []
    for name, sw in sweeps.items():
        seconds = 0.0
        source = "throughput model"
        for scene in sw.scenes.values():
            measured = measured_seconds_per_tap(db, scene["model"], scene["n_particles"])
            if measured is not None:
                seconds += measured * (sw.taps + 1)
                source = "catalog (measured)"
            else:
                seconds += realization_seconds(scene, sw.taps)
        rows.append({"sweep": name, "model": sw.model, "jobs": len(sw.scenes), "taps": sw.taps,
                     "core_hours": seconds / 3600.0, "per_job_minutes": seconds / 60.0 / max(len(sw.scenes), 1),
                     "estimate": source})
    return pd.DataFrame(rows)


def slurm_runtime_minutes(scene, taps):
    """A SLURM time limit: twice the estimate plus 10 minutes, in whole minutes."""
    return int(math.ceil(2 * realization_seconds(scene, taps) / 60.0 + 10))
