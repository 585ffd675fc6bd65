"""MC cost of the reference tap: seconds per tap and trial moves per second, one core.

The reference bed (N = 3456, 12 d x 12 d) is poured and settled with seed 0
(`--bed FILE` keeps it in a .npy file between invocations).  Each run is one
reference tap from that bed: a lift by gamma d = 0.25 d, then the settle of
config/scenes/mc_reference.yaml (random particle, cubic move, beta = inf,
delta from 0.1 d times 0.995 per 10^4 steps below acceptance 1/2, checks every
10^6 steps, stop after two consecutive checks with |d nu| < 10^-3 and
|d <y>| < 10^-3 d), drawn from the stream of tap `run` of seed 0.  Prints JSON:
seconds per tap and trial moves per second (median, min, max, all runs, wall
and CPU time), steps and acceptance per tap, and the machine.

Only the public `simcore.mc` API is used, so the same script times an older
tree: `PYTHONPATH=<that tree> python benchmarks/mc_throughput.py`
(benchmarks/ab.py alternates two trees that way).

    python benchmarks/mc_throughput.py [--runs 5] [--bed poured.npy]
"""
import argparse
import json
import os
import platform
import statistics
import time

import numba
import numpy as np

from simcore.mc import SettleParams, settle, tap_lift
from simcore.observables import ObservationParams
from simcore.packings import random_placement
from simcore.rng import stage_rng

N, L, GAMMA = 3456, 12.0, 0.25


def cpu_model():
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def machine():
    return {"platform": platform.platform(), "cpu": cpu_model(), "cpus": os.cpu_count(),
            "load_average": os.getloadavg(), "python": platform.python_version(),
            "numba": numba.__version__, "numpy": np.__version__}


def poured_bed(path=None):
    """The poured and settled reference bed of seed 0, and the pour's cost (None if loaded)."""
    if path and os.path.exists(path):
        return np.load(path), None
    obs = ObservationParams(L, L)
    t0 = time.perf_counter()
    bed = random_placement(N, L, L, stage_rng(0, 0), 0.3)
    res = settle(bed, SettleParams(delta0=0.5, max_steps=200_000_000), obs, stage_rng(0, 0))
    pour = {"steps": res.steps, "wall_s": time.perf_counter() - t0, "budget_hit": res.budget_hit}
    if path:
        np.save(path, bed)
    return bed, pour


def summary(values):
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "runs": values}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="reference taps to time")
    ap.add_argument("--first-tap", type=int, default=1, help="stream of the first timed tap")
    ap.add_argument("--bed", default=None, help=".npy file caching the poured bed")
    args = ap.parse_args(argv)
    obs = ObservationParams(L, L)
    bed, pour = poured_bed(args.bed)
    # warm-up: compiles (or loads the cached) kernels outside the timed runs
    warm = bed.copy()
    tap_lift(warm, GAMMA)
    settle(warm, SettleParams(check_interval=20_000, max_steps=20_000, consecutive=10**9), obs, stage_rng(0, 99))
    taps, rates, cpu, steps, acceptance = [], [], [], [], []
    for run in range(args.runs):
        pos = bed.copy()
        tap_lift(pos, GAMMA)
        t, c = time.perf_counter(), time.process_time()
        res = settle(pos, SettleParams(), obs, stage_rng(0, args.first_tap + run))
        wall = time.perf_counter() - t
        cpu.append(time.process_time() - c)
        taps.append(wall)
        rates.append(res.steps / wall)
        steps.append(res.steps)
        acceptance.append(res.acceptance)
    print(json.dumps({
        "benchmark": "mc_throughput",
        "scene": "reference tap: 3456 spheres, 12d x 12d, lift gamma = 0.25, settle of mc_reference.yaml",
        "seconds_per_tap": summary(taps),
        "cpu_seconds_per_tap": summary(cpu),
        "trial_moves_per_second": summary(rates),
        "steps_per_tap": steps,
        "acceptance": statistics.median(acceptance),
        "poured_bed": pour,
        "machine": machine(),
    }, indent=1))


if __name__ == "__main__":
    main()
