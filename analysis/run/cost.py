"""What a sweep will cost before it runs: core-hours, jobs and disk, from measured throughput.

MC: a settle costs steps, and steps per particle are nearly independent of N
(the check interval and the step-size schedule scale with N): on the 3456
reference bed a pour took about 8000 and a gamma = 0.25 tap about 5500 trial
moves per particle.  DEM: (motion + relaxation time) / dt steps per tap.  When
the catalog already holds complete realizations of the same model and N, their
measured wall time per tap is used instead.

The planning rates are deliberately below the fastest measured ones
(docs/PERFORMANCE.md has the current figures): a segment given in hours is sized
from them, and a SLURM job's limit is twice the estimate plus 10 minutes, so an
estimate on the slow side keeps jobs inside their limits on slower or busier
nodes and on large beds, whose neighbour data no longer fit the cache.  Raising
the rates would also re-segment sweeps that are already under way.
"""
import math
from pathlib import Path

import pandas as pd

from analysis.config.build import as_scene, dem_params, profile_top

MC_TRIALS_PER_SECOND = 1.4e7
MC_STEPS_PER_PARTICLE = {"pour": 8000.0, "tap": 5500.0}
DEM_PARTICLE_STEPS_PER_SECOND = 8.0e6   # reference scene with friction (mu = 0.1), planning rate
DEM_POUR_SECONDS = 1.5          # simulated time of a pour, s


def realization_seconds(scene, taps):
    """Estimated wall time of one realization.

    Parameters
    ----------
    scene : Scene or dict
        The typed scene (or a validated scene mapping).
    taps : int
        Taps after the initial state.

    Returns
    -------
    float
        Seconds on one core."""
    scene = as_scene(scene)
    n = scene.n_particles
    poured = scene.initial.state == "poured"
    if scene.model == "mc":
        pour = MC_STEPS_PER_PARTICLE["pour"] * n if poured else 0.0
        return (pour + MC_STEPS_PER_PARTICLE["tap"] * n * taps) / MC_TRIALS_PER_SECOND
    from simcore.dem.params import choose_dt
    p = dem_params(scene)
    dt = choose_dt(p.material, p.integrator)
    drv = scene.drive
    motion = drv.duration if drv.mode == "vibration" else 0.5 / drv.frequency
    relax = drv.relax_time if drv.relax_ke_threshold is None else drv.relax_max
    steps = (DEM_POUR_SECONDS if poured else 0.0) / dt + taps * (motion + relax) / dt
    return steps * n / DEM_PARTICLE_STEPS_PER_SECOND


def seconds_per_tap(scene):
    """Estimated wall time (s, one core) of one tap of a scene (Scene or validated mapping)."""
    scene = as_scene(scene)
    return realization_seconds(scene, 1) - realization_seconds(scene, 0)


def segment_seconds(scene, first, last):
    """Estimated wall time (s, one core) of the job that runs taps first..last (tap 0: the
    initial state) of a scene (Scene or validated mapping)."""
    scene = as_scene(scene)
    return (realization_seconds(scene, 0) if first == 0 else 0.0) + seconds_per_tap(scene) * (last - max(first, 1) + 1)


def measured_seconds_per_tap(db, model, n):
    """Median measured wall time per tap of complete realizations of (model, N), or None."""
    if not db or not Path(db).exists():
        return None
    from analysis.store.catalog import Catalog
    df = Catalog(db, create=False).realizations(model=model, status="complete", where={"n_particles": n})
    df = df[df["taps_done"] > 0]
    if not len(df):
        return None
    return float((df["wall_time"] / (df["taps_done"] + 1)).median())


# Disk: upper bounds of the uncompressed sizes (the files are compressed; benchmarks/storage.py
# measures the real size).  Per tap: the scalars (observables and diagnostics, 8 bytes each);
# per profile tap: nu(y), n_bar(y) and P(N_c) as float32; per state (a realization's final
# state and every segment's): the checkpoint and the final positions.
SCALARS_PER_TAP = 20
MC_STATE_BYTES_PER_PARTICLE = 2 * 3 * 8
DEM_STATE_BYTES_PER_PARTICLE = 2200     # positions ... tangential histories of 32 partners (mostly zeros)


def realization_bytes(scene, taps):
    """Upper bound of the size of one realization file.

    Parameters
    ----------
    scene : Scene or dict
        The typed scene (or a validated scene mapping).
    taps : int
        Taps after the initial state.

    Returns
    -------
    int
        Bytes, uncompressed."""
    scene = as_scene(scene)
    n = scene.n_particles
    bins = int(math.ceil(profile_top(scene) / scene.observe.bin_width))
    per_tap = SCALARS_PER_TAP * 8
    if scene.model == "dem" and scene.record.nu_time_series:
        dr = scene.drive
        span = (dr.duration or 0.0) + max(dr.relax_time, dr.relax_max) + 0.5 / dr.frequency
        per_tap += 2 * 8 * int(span / scene.record.series_interval + 2)
    profiles = scene.observe.profiles.count_up_to(taps) * (2 * bins + 16) * 4
    snapshots = len([t for t in scene.observe.snapshots if t <= taps]) * n * 3 * 8
    return (taps + 1) * per_tap + profiles + snapshots + state_bytes(scene)


# Memory of a run: the model's arrays per sphere (MC: positions, cells, neighbour rows; DEM:
# positions, velocities, forces, contact histories, neighbour list), a cell grid over the
# box up to the highest a tap can throw the bed, the interpreter with numpy, numba and xarray,
# and the realization itself about three times (the records, the dataset, the combined copy).
MC_BYTES_PER_PARTICLE = 2_000
DEM_BYTES_PER_PARTICLE = 10_000
BYTES_PER_CELL = 64
PROCESS_BYTES = 400e6


def memory_bytes(scene, taps):
    """Estimated peak memory of one run.

    Parameters
    ----------
    scene : Scene or dict
        The typed scene (or a validated scene mapping).
    taps : int
        Taps after the initial state.

    Returns
    -------
    float
        Bytes."""
    scene = as_scene(scene)
    n = scene.n_particles
    area = scene.box.lx * scene.box.lz
    start = n * math.pi / 6 / (area * scene.initial.fill_fraction) + 2.0     # the pour's tall region
    if scene.model == "mc":
        tap = scene.tap
        reach = start * _or(tap.lam, 1.0) + _or(tap.gamma, 0.0) + _or(tap.match_gamma, 0.0)
        per = MC_BYTES_PER_PARTICLE
    else:
        dr = scene.drive
        g = scene.gravity or 9.81
        omega = 2 * math.pi * dr.frequency
        d = scene.material.diameter
        if dr.epsilon is not None:     # A from the bed height, here the height of a bed at solids fraction 0.55
            h = n * math.pi / 6 / (area * 0.55) * d
            a = math.sqrt(2 * g * h * (dr.epsilon - 1.0)) / omega / d
        else:
            a = dr.amplitude_over_d or _or(dr.Gamma, 0.0) * g / omega ** 2 / d
        reach = start + 4 * a
        per = DEM_BYTES_PER_PARTICLE
    cells = area * (reach + 2.0)
    return PROCESS_BYTES + per * n + BYTES_PER_CELL * cells + 3 * realization_bytes(scene, taps)


def state_bytes(scene):
    """Bytes of one saved state (checkpoint and final positions) of a scene (Scene or dict)."""
    scene = as_scene(scene)
    per = MC_STATE_BYTES_PER_PARTICLE if scene.model == "mc" else DEM_STATE_BYTES_PER_PARTICLE
    return scene.n_particles * per


def _or(value, default):
    """A section's value, or `default` where the scene leaves it out (None)."""
    return default if value is None else value


def plan(config_path, db=None):
    """Per sweep: realizations, jobs (segments), core-hours, the longest job, and disk.

    An adaptive sweep (seeds: {min, max, ...}) is counted at `min` seeds per point (what
    runs first, what `snakemake -n` shows); `core_hours_max` is its cost at `max`, and
    `core_hours_pilot` an estimate from the error its points reached so far (the catalog's
    adaptive table: the seeds M a point needs grow as (error / target)^2 (M - 1) + 1,
    within [min, max]), when the catalog has run it before."""
    from analysis.config.sweep import load_config, point_name
    _, sweeps = load_config(config_path, seconds_per_tap)
    rows, rates = [], {}
    for name, sw in sweeps.items():
        seconds, longest, disk, jobs = 0.0, 0.0, 0.0, 0
        at_max, per_point = 0.0, {}
        source = "throughput model"
        first = set(sw.rounds()[0]) if sw.adaptive else None
        for pattern, mapping in sw.scenes.items():
            scene = as_scene(mapping)
            kind = (scene.model, scene.n_particles)
            if kind not in rates:          # one catalog query per (model, N), not two per realization
                rates[kind] = measured_seconds_per_tap(db, *kind)
            measured = rates[kind]
            cost = (measured or 0.0) * (sw.taps + 1) or realization_seconds(scene, sw.taps)
            at_max += cost
            if sw.adaptive:
                per_point.setdefault(point_name(pattern), []).append(cost)
                if sw.seeds[pattern] not in first:
                    continue
            segments = sw.segments[pattern]
            jobs += len(segments)
            if measured is not None:
                seconds += measured * (sw.taps + 1)
                longest = max(longest, measured * max(b - a + 1 for a, b in segments))
                source = "catalog (measured)"
            else:
                seconds += realization_seconds(scene, sw.taps)
                longest = max(longest, max(segment_seconds(scene, a, b) for a, b in segments))
            # the realization file, its segment files (the same taps again) and each segment's state
            disk += 2 * realization_bytes(scene, sw.taps) + (len(segments) - 1) * state_bytes(scene)
        rows.append({"sweep": name, "model": sw.model,
                     "realizations": len(first) * len(sw.points) if sw.adaptive else len(sw.scenes),
                     "taps": sw.taps, "jobs": jobs, "core_hours": seconds / 3600.0,
                     "core_hours_max": at_max / 3600.0,
                     "core_hours_pilot": _pilot(db, sw, per_point) if sw.adaptive else float("nan"),
                     "longest_job_hours": longest / 3600.0, "disk_GB": disk / 1e9, "estimate": source})
    return pd.DataFrame(rows)


def _pilot(db, sw, per_point):
    """Core-hours of an adaptive sweep estimated from the errors its points reached in an
    earlier run (the catalog's adaptive table), or NaN when it has not run."""
    if not db or not Path(db).exists():
        return float("nan")
    from analysis.store.catalog import Catalog
    done = Catalog(db, create=False).adaptive_points(sw.name)
    if not len(done):
        return float("nan")
    a, total = sw.adaptive, 0.0
    by_point = {r["point"]: r for _, r in done.iterrows()}
    for point, costs in per_point.items():
        r = by_point.get(point)
        if r is None or r["error"] is None or not math.isfinite(float(r["error"])) or r["seeds"] < 2:
            need = a["max"] if r is not None else a["min"]
        else:
            need = math.ceil((float(r["error"]) / a["until"]["standard_error"]) ** 2 * (r["seeds"] - 1) + 1)
        need = min(max(need, a["min"]), a["max"])
        total += sum(costs[:need])
    return total / 3600.0


def slurm_runtime_minutes(scene, first, last):
    """A SLURM time limit for the job of taps first..last: twice its estimate plus 10 minutes."""
    return int(math.ceil(2 * segment_seconds(scene, first, last) / 60.0 + 10))
