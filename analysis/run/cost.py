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


# Every job of the workflow (a segment, a realization's combine) is a process of its own:
# the interpreter, the imports, the kernels loaded from numba's cache, the files and the
# catalog opened and written, around its taps.  That start is paid once per job.
JOB_START_SECONDS = 2.0         # planning value, above the median `taprelax segment` of the tiny scene at --taps 0

# Snakemake builds the graph of every job before it runs one: about 2.5 ms and 30 kB per
# job (a dry run of sweeps of the tiny scene at 10^3 and 10^4 jobs, time growing in
# proportion), each time it starts.  Above WORKFLOW_JOBS_WARN (about a minute) `plan` and
# the workflow warn; above WORKFLOW_JOBS_MAX (about 40 minutes and 30 GB before any job
# runs) the workflow refuses the configuration.
DAG_SECONDS_PER_JOB = 2.5e-3
DAG_BYTES_PER_JOB = 30e3
WORKFLOW_JOBS_WARN = 20_000
WORKFLOW_JOBS_MAX = 1_000_000


def workflow_jobs(sweeps):
    """The jobs Snakemake schedules for sweeps: every segment and every realization's
    combine (an adaptive sweep: its first round), counted without listing them.

    Parameters
    ----------
    sweeps : dict
        {name: analysis.config.sweep.Sweep}.

    Returns
    -------
    int
    """
    total = 0
    for sw in sweeps.values():
        first = set(sw.rounds()[0]) if sw.adaptive else None
        for pattern, segments in sw.segments.items():
            if first is None or sw.seeds[pattern] in first:
                total += len(segments) + 1
    return total


def job_count_warning(jobs):
    """What to say of a workflow of `jobs` jobs (int): None when Snakemake schedules them
    in reasonable time, else one line (str) naming the count and the time it takes."""
    if jobs <= WORKFLOW_JOBS_WARN:
        return None
    seconds, gigabytes = jobs * DAG_SECONDS_PER_JOB, jobs * DAG_BYTES_PER_JOB / 1e9
    took = next(f"{seconds / unit:.2g} {name}" for unit, name in ((86400, "days"), (3600, "h"), (60, "min"), (1, "s"))
                if seconds >= 2 * unit or unit == 1)
    what = f"{jobs} workflow jobs (segments and combines)"
    if jobs > WORKFLOW_JOBS_MAX:
        what += (f", more than the {WORKFLOW_JOBS_MAX} the workflow schedules: Snakemake would need about {took} and "
                 f"{gigabytes:.2g} GB to build their graph")
    else:
        what += (f": Snakemake needs about {took} and {gigabytes:.2g} GB to build their graph, before any job "
                 "runs, each time it starts")
    return what + "; use longer segments (segment: {hours: ...} or more taps), fewer seeds or fewer swept values"


def check_workflow_jobs(sweeps):
    """The workflow's check of its size, before Snakemake lists any job.

    Parameters
    ----------
    sweeps : dict
        {name: analysis.config.sweep.Sweep}.

    Returns
    -------
    str or None
        A warning (job_count_warning), or None.

    Raises
    ------
    SceneError
        Above WORKFLOW_JOBS_MAX jobs.
    """
    from analysis.config.scene import SceneError
    jobs = workflow_jobs(sweeps)
    if jobs > WORKFLOW_JOBS_MAX:
        raise SceneError(job_count_warning(jobs))
    return job_count_warning(jobs)


def plan(config_path, db=None):
    """Per sweep: realizations, jobs (segments), core-hours, the longest job, and disk.

    The core-hours count the taps and JOB_START_SECONDS for every job (each segment and
    each realization's combine).  Realizations of one scene (the seeds of a point) are
    costed once, and segments counted, not listed: the time and memory of a plan do not
    grow with its jobs.  An adaptive sweep (seeds: {min, max, ...}) is counted at `min`
    seeds per point (what runs first, what `snakemake -n` shows); `core_hours_max` is its
    cost at `max`, and `core_hours_pilot` an estimate from the error its points reached
    so far (the catalog's adaptive table: the seeds M a point needs grow as
    (error / target)^2 (M - 1) + 1, within [min, max]), when the catalog has run it before.

    Parameters
    ----------
    config_path : path
        The sweep configuration.
    db : path, optional
        A catalog whose complete realizations give measured wall times per tap.

    Returns
    -------
    pandas.DataFrame
        One row per sweep; `attrs["workflow_jobs"]` holds workflow_jobs() of them all.
    """
    from analysis.config.sweep import load_config, point_name
    _, sweeps = load_config(config_path, seconds_per_tap)
    rows, rates = [], {}
    for name, sw in sweeps.items():
        seconds, longest, disk, jobs, starts = 0.0, 0.0, 0.0, 0, 0
        at_max, per_point, costed = 0.0, {}, {}
        source = "throughput model"
        first = set(sw.rounds()[0]) if sw.adaptive else None
        for pattern, mapping in sw.scenes.items():
            segments = sw.segments[pattern]
            if id(mapping) not in costed:     # the seeds of a point share their scene and its cost
                costed[id(mapping)] = _realization_cost(as_scene(mapping), sw.taps, segments, db, rates)
            cost, run, job, size, measured = costed[id(mapping)]
            at_max += cost
            if sw.adaptive:
                per_point.setdefault(point_name(pattern), []).append(cost)
                if sw.seeds[pattern] not in first:
                    continue
            jobs += len(segments)
            starts += len(segments) + 1
            seconds += run
            longest = max(longest, job)
            disk += size
            if measured:
                source = "catalog (measured)"
        rows.append({"sweep": name, "model": sw.model,
                     "realizations": len(first) * len(sw.points) if sw.adaptive else len(sw.scenes),
                     "taps": sw.taps, "jobs": jobs, "core_hours": seconds / 3600.0,
                     "core_hours_max": at_max / 3600.0,
                     "core_hours_pilot": _pilot(db, sw, per_point) if sw.adaptive else float("nan"),
                     "longest_job_hours": longest / 3600.0, "disk_GB": disk / 1e9,
                     "start_core_hours": starts * JOB_START_SECONDS / 3600.0, "estimate": source})
    table = pd.DataFrame(rows)
    table.attrs["workflow_jobs"] = workflow_jobs(sweeps)
    return table


def _realization_cost(scene, taps, segments, db, rates):
    """One realization of `scene` in `segments` (analysis.config.sweep.Segments), each
    job's start (JOB_START_SECONDS) included: (seconds at the measured or modelled rate,
    seconds counted in the plan, the longest job's seconds, disk bytes, measured?);
    `rates` caches the catalog's rate per (model, N)."""
    kind = (scene.model, scene.n_particles)
    if kind not in rates:          # one catalog query per (model, N), not two per realization
        rates[kind] = measured_seconds_per_tap(db, *kind)
    measured = rates[kind]
    starts = (len(segments) + 1) * JOB_START_SECONDS        # its segments and its combine
    cost = ((measured or 0.0) * (taps + 1) or realization_seconds(scene, taps)) + starts
    if measured is not None:
        run, job = measured * (taps + 1), measured * segments.longest()
    else:
        # the first segment holds the initial state, the last may be shorter: those and the second are every length
        run = realization_seconds(scene, taps)
        job = max(segment_seconds(scene, *segments[k]) for k in {0, 1, len(segments) - 1} if k < len(segments))
    # the realization file, its segment files (the same taps again) and each segment's state
    size = 2 * realization_bytes(scene, taps) + (len(segments) - 1) * state_bytes(scene)
    return cost, run + starts, job + JOB_START_SECONDS, size, measured is not None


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
