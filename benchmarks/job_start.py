"""How long a job takes to start: from process start to the end of its first tap.

For the tiny MC scene (`.test/config/scenes/mc_tiny.yaml`) and the small DEM scene
(`config/scenes/dem_small.yaml`) it runs, as the workflow runs a segment's job,

    python -m analysis.cli segment SCENE --seed 0 --taps 1 --first-tap 0 --supersede-older \
        --realization-taps 1 --record-failure --resume --out OUT

`--rounds` times each (after one untimed run, so that numba's cache is warm), with
TAPRELAX_TAP_TIMES set, so that the run says on stderr when each tap ends.  Times are
wall-clock, from time.time() in this process just before the child is started:

- first_tap_seconds: to the end of tap 1 (the first tap after the initial state);
- prepare_end_seconds: to the end of tap 0 (the pour: the initial state);
- exit_seconds: to the process's exit, the file written; cpu_seconds: the CPU time the
  job used (user and system), which a loaded machine changes less than wall time;
- prepare_seconds, tap_seconds: the run's own wall time of tap 0 and tap 1 (the file's
  `wall_time`), the first kernel calls' load from numba's cache included;
- cache_load_seconds: tap 0's wall time in a fresh process less that of a second pour
  in the same process (numba loading the kernels from its cache, and its first calls);
- imports: the cumulative import time of the heavy modules the command imports
  (`python -X importtime`), in s; import_seconds_by_package: the sum of the modules' own
  import times of the ten slowest packages, and of all; and `interpreter_seconds`,
  `python -c pass`.

With the medians it prints the load average, since the machine may be shared.

    python benchmarks/job_start.py [--rounds 7] [--scene mc_tiny|dem_small ...]
"""
import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENES = {"mc_tiny": ROOT / ".test" / "config" / "scenes" / "mc_tiny.yaml",
          "dem_small": ROOT / "config" / "scenes" / "dem_small.yaml"}
HEAVY = ("numpy", "numba", "llvmlite", "scipy", "xarray", "pandas", "netCDF4", "dask", "yaml", "jsonschema",
         "psutil", "tqdm", "simcore", "analysis.cli", "analysis.run.realization", "analysis.store.realization")
PREPARE_TWICE = """
import sys, time
from analysis.config.scene import Scene
from analysis.config.build import build_simulation
from simcore.rng import stage_rng
scene = Scene.load(sys.argv[1], [])
times = []
for _ in range(2):
    sim = build_simulation(scene)
    t0 = time.perf_counter()
    sim.prepare(stage_rng(0, 0))
    times.append(time.perf_counter() - t0)
print(times[0] - times[1])
"""


def command(scene, out):
    return [sys.executable, "-m", "analysis.cli", "segment", str(scene), "--seed", "0", "--taps", "1",
            "--first-tap", "0", "--supersede-older", "--realization-taps", "1", "--record-failure", "--resume",
            "--out", str(out)]


def env():
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
                TAPRELAX_TAP_TIMES="1")


def one_run(scene, out):
    """{first_tap_seconds, prepare_end_seconds, exit_seconds, prepare_seconds, tap_seconds} of one job."""
    from analysis.store.realization import open_realization
    for p in (out, Path(f"{out}.parts")):
        if p.is_file():
            p.unlink()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.time()
    proc = subprocess.run(command(scene, out), env=env(), cwd=ROOT, capture_output=True, text=True)
    t_exit = time.time()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{scene}: exit {proc.returncode}: {proc.stderr.strip()}")
    done = {}
    for line in proc.stderr.splitlines():
        if line.startswith("taprelax: tap ") and " done at " in line:
            done[int(line.split()[2])] = float(line.rsplit(" ", 1)[1]) - t0
    wall = open_realization(out)["wall_time"].values
    return {"first_tap_seconds": done[1], "prepare_end_seconds": done[0], "exit_seconds": t_exit - t0,
            "cpu_seconds": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
            "prepare_seconds": float(wall[0]), "tap_seconds": float(wall[1])}


def import_times(scene, out):
    """({module: cumulative import time in s} of the heavy modules a job imports,
    {package: the sum of its modules' own import times in s} of the ten slowest packages)."""
    if out.is_file():
        out.unlink()
    cmd = [sys.executable, "-X", "importtime", *command(scene, out)[1:]]
    proc = subprocess.run(cmd, env=env(), cwd=ROOT, capture_output=True, text=True)
    times, own = {}, {}
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, cumulative, name = line[len("import time:"):].split("|")
        name = name.strip()
        if name in HEAVY:
            times[name] = max(times.get(name, 0.0), int(cumulative) / 1e6)
        package = name.split(".")[0]
        own[package] = own.get(package, 0.0) + int(self_us) / 1e6
    slowest = dict(sorted(own.items(), key=lambda kv: -kv[1])[:10])
    return times, {"total": sum(own.values()), **slowest}


def median_of(rounds, key):
    values = [r[key] for r in rounds]
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7, help="timed jobs per scene (at least 5)")
    ap.add_argument("--scene", action="append", choices=sorted(SCENES), help="default: both")
    args = ap.parse_args()
    results = {}
    with tempfile.TemporaryDirectory(prefix="taprelax-start-") as tmp:
        out = Path(tmp) / "r.nc"
        t0 = time.time()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        interpreter = time.time() - t0
        for name in args.scene or sorted(SCENES):
            scene = SCENES[name]
            one_run(scene, out)                       # numba's cache warm, files in the page cache
            load_before = os.getloadavg()[0]
            rounds = [one_run(scene, out) for _ in range(max(args.rounds, 1))]
            prepare_again = subprocess.run([sys.executable, "-c", PREPARE_TWICE, str(scene)], env=env(), cwd=ROOT,
                                           capture_output=True, text=True, check=True)
            results[name] = {
                **{key: median_of(rounds, key) for key in rounds[0]},
                "cache_load_seconds": float(prepare_again.stdout.strip()),
                **dict(zip(("imports", "import_seconds_by_package"), import_times(scene, out))),
                "load_average": [load_before, os.getloadavg()[0]],
            }
    print(json.dumps({"rounds": args.rounds, "interpreter_seconds": interpreter, "cpus": os.cpu_count(),
                      "scenes": results}, indent=2))


if __name__ == "__main__":
    main()
