"""Per-sphere cost against N for both models, on beds tiled from one settled bed.

A bed of 864 spheres on a 6 d x 6 d floor is poured and settled with MC (seed 0);
m x m lateral copies of it (m = 1, 2, 4, 8 by default) give N = 864, 3456,
13 824 and 55 296 on (6 m d)^2 floors, the same packing at every size.

- MC: the bed is lifted by 0.25 d and settled for `--mc-steps-per-sphere` trial
  moves per sphere with the reference rule, the schedule scaled per sphere
  (delta adapted every 10^4 N / 3456 steps), so every size sees the same
  sequence of step sizes.  Rate: trial moves per second.
- DEM: the same bed, in metres (d = 0.02 m, the reference material of
  benchmarks/dem_throughput.py, mu = 0.1, K1 = 10^5 N/m), first brought to rest by
  the DEM itself on the 864-sphere floor (a hard-sphere bed sinks into its
  contacts under gravity: timed as it is, every size would be timed in that
  transient), then tiled and given as the initial state of a `DEMSimulation`
  with the floor at rest; `--dem-steps` steps are timed after `--dem-warm-up`
  steps (the tangential forces the tiles start without build up).  The tiles'
  copies of one sphere move alike, so every size does the same work per sphere.
  Numbered as tiled (random within each tile) or, with `--dem-cell-order`,
  cell by cell as a DEM pour numbers its bed.  Rate: particle-steps per second.

Sizes are visited round-robin `--repeats` times (noise on a shared machine is then
spread over all sizes); medians, ranges and max/min of the medians are printed
as JSON.

    python benchmarks/scaling.py [--tiles 1 2 4 8] [--repeats 3] [--models mc dem]
"""
import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parent))      # mc_throughput's helpers; PYTHONPATH still wins

from mc_throughput import machine  # noqa: E402
from simcore.grid import cell_order  # noqa: E402
from simcore.mc import SettleParams, settle, tap_lift  # noqa: E402
from simcore.observables import ObservationParams  # noqa: E402
from simcore.packings import random_placement  # noqa: E402
from simcore.rng import stage_rng  # noqa: E402

BASE_N, BASE_L = 864, 6.0


def base_bed(path=None):
    if path and os.path.exists(path):
        return np.load(path)
    pos = random_placement(BASE_N, BASE_L, BASE_L, stage_rng(0, 0), 0.3)
    settle(pos, SettleParams(delta0=0.5, check_interval=round(1e6 * BASE_N / 3456)),
           ObservationParams(BASE_L, BASE_L), stage_rng(0, 0))
    if path:
        np.save(path, pos)
    return pos


def tile(pos, m, length):
    """m x m lateral copies of a periodic bed of side `length`."""
    out = [pos + [a * length, 0.0, b * length] for a in range(m) for b in range(m)]
    return np.ascontiguousarray(np.vstack(out))


def mc_rate(bed, length, steps_per_sphere, seed):
    n = bed.shape[0]
    pos = bed.copy()
    tap_lift(pos, 0.25)
    params = SettleParams(adapt_interval=max(1, round(1e4 * n / 3456)), check_interval=steps_per_sphere * n,
                          max_steps=steps_per_sphere * n, consecutive=10**9)
    t = time.perf_counter()
    res = settle(pos, params, ObservationParams(length, length), stage_rng(seed, 1))
    return res.steps / (time.perf_counter() - t)


def dem_simulation(bed, length, settle=False, warm_up=200):
    from simcore.dem import DEMParams, DEMSimulation, Drive, Integrator, Material
    params = DEMParams(n=bed.shape[0], lx=length, lz=length,
                       material=Material(diameter=0.02, density=1200.0, restitution=0.9, friction=0.1,
                                         k1=1.0e5, k0_over_k1=0.8),
                       integrator=Integrator(steps_per_collision=25.0), drive=Drive(amplitude=0.0),
                       initial="given", settle_initial=settle)
    sim = DEMSimulation(params, positions_in_d=bed)
    sim.prepare(stage_rng(0, 0))
    if warm_up:
        sim.advance(0, warm_up, "warm-up")
    return sim


def dem_base_bed(base, path=None):
    """The 864-sphere bed brought to rest by the DEM (positions in d; cached beside --bed)."""
    if path and os.path.exists(path):
        return np.load(path)
    pos = dem_simulation(base, BASE_L, settle=True, warm_up=0).positions_in_d()
    if path:
        np.save(path, pos)
    return pos


def dem_rate(sim, state, steps):
    sim.restore(state)
    t = time.perf_counter()
    done = sim.advance(0, steps, "benchmark")
    return sim.n * done / (time.perf_counter() - t)


def stats(v):
    return {"median": statistics.median(v), "min": min(v), "max": max(v), "runs": v}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiles", type=int, nargs="*", default=[1, 2, 4, 8])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--models", nargs="*", default=["mc", "dem"])
    ap.add_argument("--mc-steps-per-sphere", type=int, default=3000)
    ap.add_argument("--dem-steps", type=int, default=300)
    ap.add_argument("--dem-warm-up", type=int, default=200, help="steps run before the timed state is taken")
    ap.add_argument("--dem-cell-order", action="store_true", help="number the DEM tiles cell by cell")
    ap.add_argument("--bed", default=None, help=".npy file caching the settled 864-sphere bed")
    args = ap.parse_args(argv)
    base = base_bed(args.bed)
    beds = {m: tile(base, m, BASE_L) for m in args.tiles}
    dem = {}
    if "dem" in args.models:
        dem_base = dem_base_bed(base, args.bed and f"{os.path.splitext(args.bed)[0]}_dem_settled.npy")
        for m in args.tiles:
            bed = tile(dem_base, m, BASE_L)
            if args.dem_cell_order:
                bed = bed[cell_order(bed, BASE_L * m, BASE_L * m)]
            sim = dem_simulation(bed, BASE_L * m, warm_up=args.dem_warm_up)
            dem[m] = (sim, sim.checkpoint())
    if "mc" in args.models:   # compile outside the timings
        mc_rate(beds[args.tiles[0]], BASE_L * args.tiles[0], 5, 99)
    rates = {model: {m: [] for m in args.tiles} for model in args.models}
    for r in range(args.repeats):
        for m in args.tiles:
            if "mc" in args.models:
                rates["mc"][m].append(mc_rate(beds[m], BASE_L * m, args.mc_steps_per_sphere, 1 + r))
            if "dem" in args.models:
                rates["dem"][m].append(dem_rate(*dem[m], args.dem_steps))
            print(f"repeat {r} tiles {m} done", file=sys.stderr, flush=True)
    out = {"benchmark": "scaling", "base_bed": f"{BASE_N} spheres, {BASE_L:g} d x {BASE_L:g} d, MC-settled, seed 0",
           "mc_steps_per_sphere": args.mc_steps_per_sphere, "dem_steps": args.dem_steps,
           "dem_warm_up": args.dem_warm_up, "dem_numbering": "cell order" if args.dem_cell_order else "as tiled",
           "dem_bed": "the MC bed brought to rest by the DEM, then tiled", "models": {},
           "machine": machine()}
    units = {"mc": "trial moves per second", "dem": "particle-steps per second (mu = 0.1, floor at rest)"}
    for model in args.models:
        per_n = {str(beds[m].shape[0]): stats(rates[model][m]) for m in args.tiles}
        med = [v["median"] for v in per_n.values()]
        out["models"][model] = {"units": units[model], "by_n": per_n, "max_over_min": max(med) / min(med)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
