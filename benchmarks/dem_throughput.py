"""DEM throughput: particle-steps per second on one core, settled 3456-sphere bed.

The reference bed (12 d x 12 d, N = 3456, d = 0.02 m, rho = 1200 kg/m^3,
e = 0.9, K1 = 1e5 N/m, K0/K1 = 0.8, dt = t_c/25) is poured once per friction
coefficient and cached under results/benchmarks/ (git-ignored).  Then, from the
settled state, the kernel is timed
  - with the floor at rest (the dense, slowest case), and
  - during a tap (f = 7.5 Hz, a/d = 0.4413, Gamma = 2): the half-sine motion
    and the flight and landing of the bed that follow it,
each `--repeats` times from the same state; the median is reported.  Output:
one JSON document on stdout.

    PYTHONPATH=. python benchmarks/dem_throughput.py [--repeats 5] [--steps 2000]
"""
import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numba
import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))      # the repo as a fallback: PYTHONPATH (benchmarks/ab.py) wins

from simcore.dem import DEMParams, DEMSimulation, Drive, Integrator, Material  # noqa: E402
from simcore.rng import stage_rng  # noqa: E402

CACHE = Path(__file__).resolve().parents[1] / "results" / "benchmarks"


def cpu_model():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def reference_params(mu, n=3456, k1=1.0e5, steps_per_collision=25.0):
    return DEMParams(n=n, lx=12.0, lz=12.0,
                     material=Material(diameter=0.02, density=1200.0, restitution=0.9, friction=mu,
                                       k1=k1, k0_over_k1=0.8),
                     integrator=Integrator(steps_per_collision=steps_per_collision),
                     drive=Drive(mode="tap", frequency=7.5, amplitude=0.4413 * 0.02))


def settled_bed(mu, seed=0, n=3456):
    """A DEMSimulation holding the settled poured bed (from the cache when present)."""
    sim = DEMSimulation(reference_params(mu, n))
    # the name changes with whatever changes the poured bed (v2: cell-ordered numbering before the pour)
    path = CACHE / f"dem_bed_v2_n{n}_mu{mu:g}_seed{seed}_dt{sim.dt:.6e}_skin{sim.params.integrator.skin:g}.npz"
    if path.exists():
        with np.load(path) as z:
            sim.restore({k: z[k] for k in z.files})
        return sim, None
    t0 = time.perf_counter()
    diag = sim.prepare(stage_rng(seed, 0))
    diag["wall_time"] = time.perf_counter() - t0
    CACHE.mkdir(parents=True, exist_ok=True)
    np.savez(path, **sim.checkpoint())
    return sim, diag


def time_steps(sim, state, nsteps, drive):
    sim.restore(state)
    sim.D[:] = 0.0
    sim._set_drive(*drive)
    t0 = time.perf_counter()
    done = sim.advance(0, nsteps, "benchmark")
    wall = time.perf_counter() - t0
    return sim.n * done / wall, int(sim.D[3])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=2000, help="steps per timing with the floor at rest")
    ap.add_argument("--tap-time", type=float, default=0.15, help="simulated seconds of a tap to time")
    ap.add_argument("--mu", type=float, nargs="*", default=[0.1, 0.0])
    args = ap.parse_args(argv)
    out = {"benchmark": "dem_throughput", "units": "particle-steps per second, one core",
           "machine": {"platform": platform.platform(), "cpu": cpu_model(), "cpus": os.cpu_count(),
                       "python": platform.python_version(), "numba": numba.__version__,
                       "numpy": np.__version__, "numba_threads": numba.config.NUMBA_NUM_THREADS},
           "cases": []}
    for mu in args.mu:
        sim, pour = settled_bed(mu)
        state = sim.checkpoint()
        dr = sim.params.drive
        tap_drive = (dr.amplitude, 2 * np.pi * dr.frequency, dr.motion_time)
        tap_steps = int(args.tap_time / sim.dt)
        sim.advance(0, 10, "warm-up")           # compile outside the timings
        case = {"mu": mu, "n": sim.n, "dt": sim.dt, "dt_over_tc": sim.dt / sim.t_c,
                "mean_list_entries": float(sim.nbn.mean())}
        if pour:
            case["pour"] = pour
        for name, drive, steps in (("floor_at_rest", (0.0, 0.0, 0.0), args.steps),
                                   ("tap", tap_drive, tap_steps)):
            rates, rebuilds = [], 0
            for _ in range(args.repeats):
                r, rebuilds = time_steps(sim, state, steps, drive)
                rates.append(r)
            sim.restore(state)
            _, loaded, _, _ = sim.census()
            case[name] = {"steps": steps, "median": statistics.median(rates), "min": min(rates),
                          "max": max(rates), "runs": rates, "rebuilds_per_run": rebuilds}
        case["contacts_per_particle"] = 2.0 * loaded / sim.n
        out["cases"].append(case)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
