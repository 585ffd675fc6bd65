"""A full-size rehearsal of config/paper_mc_full.yaml: its results tree finished, and
what the commands that read it cost.

The tree has the shape of the full study - its sweeps, swept points, seeds and the
same number of segments per realization (270 realizations, 1350 segment files, the
ensembles, figures, report and catalog) - built by the real workflow from tiny real
files: a copy of the configuration whose scene is shrunk to the 72-sphere bed of
.test/config/scenes/mc_tiny.yaml, one tap per segment.  Building runs Snakemake for
real (`snakemake --cores 2`), with each job's `python -m analysis.cli` run in a fork
of one warm process (benchmarks/forkserver.py) instead of a fresh interpreter: the
same command on the same arguments, without its start-up.  Then, each on its own,
with the load and the CPU time of its process tree:

- dry_run: `snakemake -n` with everything done (must say there is nothing to do),
  more than once (`--repeats`);
- integrity_check: the share of the dry run spent in the workflow's start-up check
  of the results against the catalog, from a cProfile run of the dry run, with the
  functions that take the most time;
- catalog_sync: `taprelax catalog --sync`;
- catalog_merge, catalog_rebuild: `taprelax catalog --merge` (the job records into the
  database) and `--rebuild` (the database anew from the files and records alone);
- pull: `taprelax pull` of one sweep (`--pull-sweep`);
- plan: `taprelax plan config/paper_mc_full.yaml` (with the rehearsal's catalog).

    python benchmarks/rehearsal.py                      build in a temporary folder, time, remove it
    python benchmarks/rehearsal.py --keep DIR           build in DIR (or finish its build), time, keep it
    python benchmarks/rehearsal.py --keep DIR --build-only
    python benchmarks/rehearsal.py --reuse DIR          time a tree built before
    python benchmarks/rehearsal.py --shape small ...    a few realizations (a check of the script)

Prints one JSON document; exits 1 when a step fails or the dry run has work to do.
"""
import argparse
import contextlib
import copy
import json
import os
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT))                           # the repo as a fallback: PYTHONPATH wins
sys.path.append(str(Path(__file__).resolve().parent))

from forkserver import ForkServer                   # noqa: E402

FULL = ROOT / "config" / "paper_mc_full.yaml"
TINY = ROOT / ".test" / "config" / "scenes" / "mc_tiny.yaml"
CONFIG = "config/rehearsal.yaml"                     # in the rehearsal folder
SCENE = "config/scenes/rehearsal_tiny.yaml"
LIMIT_S = 60.0
# a crystal of 4 layers has no cells 2 d (the default) or 1 d clear of the floor and the surface
TINY_OPTIONS = {"voronoi": {"floor_margin": 0.5, "surface_margin": 0.5}}


def full_shape(config_path=FULL):
    """The segments per realization of each sweep of the full configuration.

    Parameters
    ----------
    config_path : Path
        The sweep configuration.

    Returns
    -------
    dict
        {sweep: {"realizations": int, "segments": sorted list of the distinct numbers
        of segments per realization}}.
    """
    from analysis.config.sweep import load_sweeps
    from analysis.run.cost import seconds_per_tap
    with contextlib.chdir(ROOT):                     # its scene paths are relative to the repo
        sweeps = load_sweeps(yaml.safe_load(Path(config_path).read_text()), seconds_per_tap)
    return {name: {"realizations": len(sw.scenes), "segments": sorted({len(s) for s in sw.segments.values()})}
            for name, sw in sweeps.items()}


def rehearsal_config(shape="full"):
    """The full configuration with its scene shrunk: same sweeps, points and seeds, one
    tap per segment and as many segments per realization as the full one runs.

    Parameters
    ----------
    shape : {"full", "small"}
        "small": two values of each swept key, one seed, two segments, nu_vs_tap only.

    Returns
    -------
    dict
        The configuration.
    """
    config = copy.deepcopy(yaml.safe_load(FULL.read_text()))
    counts = full_shape()
    config.pop("segment", None)
    for name, spec in config["sweeps"].items():
        spec["scene"] = SCENE
        spec["taps"] = max(counts[name]["segments"]) if shape == "full" else 2
        spec["segment"] = {"taps": 1}
        spec["options"] = {k: v for k, v in TINY_OPTIONS.items() if k in spec.get("analyses", [])}
        if shape == "small":
            spec["seeds"] = 1
            spec["analyses"] = ["nu_vs_tap"]
            spec["options"] = {}
            for key, values in spec.get("sweep", {}).items():
                if isinstance(values, dict):           # a range: its first two values
                    values = [values["start"], round(values["start"] + values["step"], 12)]
                spec["sweep"][key] = list(values)[:2]
    return config


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def build(folder, shape="full", log=sys.stderr):
    """Write the rehearsal configuration into `folder` and run the workflow on it.

    Parameters
    ----------
    folder : Path
        An empty or missing folder, or one built before (Snakemake runs what is missing).
    shape : {"full", "small"}
        See `rehearsal_config`.
    log : file
        Where to say what is happening.

    Returns
    -------
    dict
        wall_s, cpu_s (seconds), the files made and the expected counts.
    """
    folder = Path(folder)
    (folder / "config" / "scenes").mkdir(parents=True, exist_ok=True)
    scene = yaml.safe_load(TINY.read_text())
    scene["n_particles"] = 64        # crystal starts need whole layers of lx x lz = 16 spheres
    (folder / SCENE).write_text(yaml.safe_dump(scene, sort_keys=False))
    config = rehearsal_config(shape)
    (folder / CONFIG).write_text(yaml.safe_dump(config, sort_keys=False))
    print(f"rehearsal: building {folder} ({shape} shape)", file=log, flush=True)
    with tempfile.TemporaryDirectory(prefix="reh-") as short:     # a socket's path is limited
        with ForkServer(short, TINY, _env()) as server:
            code = ("import sys; from snakemake.cli import main; "
                    f"sys.executable = {str(server.shim)!r}; sys.argv[0] = 'snakemake'; main()")
            step = _timed([sys.executable, "-c", code, "-s", str(ROOT / "Snakefile"), "--cores", "2",
                           "--configfile", CONFIG], folder, folder / "build.log", timeout=3600)
        step["jobs_cpu_s"] = round(server.cpu_s, 2)       # the forked jobs' (step's cpu_s: Snakemake's, scripts')
    step.update(files=count_files(folder), expected=expected_counts(config, folder))
    step["complete"] = step["files"]["segments"] == step["expected"]["segments"] and \
        step["files"]["realizations"] == step["expected"]["realizations"] and step["rc"] == 0
    return step


def expected_counts(config, folder):
    """{"realizations": n, "segments": n} the rehearsal configuration in `folder` asks for."""
    from analysis.config.sweep import load_sweeps
    with contextlib.chdir(folder):
        sweeps = load_sweeps(config)
    return {"realizations": sum(len(s.scenes) for s in sweeps.values()),
            "segments": sum(len(seg) for s in sweeps.values() for seg in s.segments.values())}


def count_files(folder):
    """The netCDF files of each kind under folder/results."""
    results = Path(folder) / "results"
    return {"realizations": sum(1 for _ in (results / "realizations").rglob("*.nc")),
            "segments": sum(1 for _ in (results / "segments").rglob("*.nc")),
            "datasets": sum(1 for _ in (results / "datasets").rglob("*.nc")),
            "figures": sum(1 for _ in (results / "figures").rglob("*.png")),
            "catalog_bytes": (results / "catalog.sqlite").stat().st_size
            if (results / "catalog.sqlite").exists() else None}


def _timed(argv, cwd, out, timeout=600.0):
    """Run argv, its stdout and stderr to `out`; wall time, CPU time of its process tree,
    peak memory and the load before and after."""
    load = os.getloadavg()
    start = time.perf_counter()
    with open(out, "w") as fh:
        proc = subprocess.Popen(argv, cwd=cwd, env=_env(), stdout=fh, stderr=subprocess.STDOUT)
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - start > timeout:
                proc.kill()
            time.sleep(0.02)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return {"wall_s": round(time.perf_counter() - start, 2), "cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
            "user_s": round(usage.ru_utime, 2), "sys_s": round(usage.ru_stime, 2),
            "max_rss_MB": round(usage.ru_maxrss / 1024, 1), "rc": proc.returncode,
            "load_before": [round(x, 2) for x in load], "load_after": [round(x, 2) for x in os.getloadavg()],
            "log": str(out)}


def _snakemake(*extra):
    return [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "--configfile", CONFIG, *extra]


def profile_summary(path, top=15):
    """From a cProfile file: the total, the integrity check's cumulative time and the
    functions of the most cumulative time outside Python's own machinery."""
    stats = pstats.Stats(str(path))
    total = stats.total_tt
    rows = []
    check = None
    for (file, line, name), (_, calls, tottime, cumtime, _) in stats.stats.items():
        if name == "check_results" and file.endswith(".smk"):
            check = cumtime
        rows.append({"function": f"{Path(file).name}:{line}({name})", "calls": calls,
                     "tottime_s": round(tottime, 3), "cumtime_s": round(cumtime, 3),
                     "ours": str(ROOT) in file})
    ours = sorted((r for r in rows if r["ours"]), key=lambda r: -r["cumtime_s"])[:top]
    own = sorted(rows, key=lambda r: -r["tottime_s"])[:top]
    for r in ours + own:
        r.pop("ours", None)
    return {"total_s": round(total, 2), "check_results_s": None if check is None else round(check, 2),
            "share": None if check is None else round(check / total, 3),
            "taprelax_by_cumtime": ours, "all_by_tottime": own}


def rehearse(folder, repeats=2, sweep="mc_lift"):
    """Time the steps on a built rehearsal folder.

    Parameters
    ----------
    folder : Path
        A folder made by `build`.
    repeats : int
        Dry runs to time.
    sweep : str
        The sweep to pull.

    Returns
    -------
    dict
        One entry per step (see the module's docstring).
    """
    folder = Path(folder).resolve()
    logs = folder / "rehearsal-logs"
    logs.mkdir(exist_ok=True)
    steps = {}
    runs = []
    for k in range(repeats):
        run = _timed(_snakemake("-n"), folder, logs / f"dry_run_{k}.log")
        run["nothing_to_do"] = "Nothing to be done" in Path(run["log"]).read_text()
        runs.append(run)
    steps["dry_run"] = {"runs": runs, "wall_s": min(r["wall_s"] for r in runs),
                        "ok": all(r["rc"] == 0 and r["nothing_to_do"] for r in runs)}
    prof = logs / "dry_run.prof"
    run = _timed([sys.executable, "-m", "cProfile", "-o", str(prof), *_snakemake("-n")[1:]],
                 folder, logs / "dry_run_profiled.log")
    run["profiled_dry_run_wall_s"] = run.pop("wall_s")
    run["ok"] = run["rc"] == 0 and prof.exists()
    if prof.exists():
        run["profile"] = profile_summary(prof)
        share = run["profile"]["share"]
        run["share_of_dry_run"] = share
        run["wall_s"] = None if share is None else round(share * steps["dry_run"]["wall_s"], 2)
    steps["integrity_check"] = run
    cli = [sys.executable, "-m", "analysis.cli"]
    run = _timed([*cli, "catalog", "--db", "results/catalog.sqlite", "--sync", "--format", "csv"],
                 folder, logs / "catalog_sync.log")
    run["ok"] = run["rc"] == 0
    steps["catalog_sync"] = run
    for name, flag in (("catalog_merge", "--merge"), ("catalog_rebuild", "--rebuild")):
        run = _timed([*cli, "catalog", "--db", "results/catalog.sqlite", flag, "--format", "csv"],
                     folder, logs / f"{name}.log")
        run["ok"] = run["rc"] == 0
        steps[name] = run
    out = folder / f"pull_{sweep}.nc"
    out.unlink(missing_ok=True)
    run = _timed([*cli, "pull", "--db", "results/catalog.sqlite", "--sweep", sweep, "--out", out.name],
                 folder, logs / "pull.log")
    run["ok"] = run["rc"] == 0 and out.exists()
    steps["pull"] = run
    run = _timed([*cli, "plan", str(FULL.relative_to(ROOT)), "--db", str(folder / "results" / "catalog.sqlite")],
                 ROOT, logs / "plan.log")
    run["ok"] = run["rc"] == 0
    steps["plan"] = run
    for step in steps.values():
        wall = step.get("wall_s")
        step["within_limit"] = wall is not None and wall < LIMIT_S
    return steps


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--keep", metavar="DIR",
                   help="build in DIR (new or empty; a rehearsal folder: its build goes on) and keep it")
    p.add_argument("--reuse", metavar="DIR", help="time a rehearsal folder built before (no build)")
    p.add_argument("--build-only", action="store_true", help="build, do not time (with --keep)")
    p.add_argument("--shape", choices=["full", "small"], default="full")
    p.add_argument("--repeats", type=int, default=2, help="dry runs to time")
    p.add_argument("--pull-sweep", default="mc_lift")
    args = p.parse_args(argv)
    if args.reuse and (args.keep or args.build_only):
        p.error("--reuse times an existing folder: no --keep or --build-only with it")
    if args.build_only and not args.keep:
        p.error("--build-only needs --keep DIR")
    report = {"machine": {"cpus": os.cpu_count(), "uptime": subprocess.run(["uptime"], capture_output=True,
                                                                            text=True).stdout.strip()},
              "limit_s": LIMIT_S, "full_config": str(FULL.relative_to(ROOT)), "full_shape": full_shape()}
    scratch = None
    if args.reuse:
        folder = Path(args.reuse)
        if not (folder / CONFIG).exists():
            p.error(f"{folder} holds no {CONFIG}: not a rehearsal folder")
    else:
        folder = Path(args.keep) if args.keep else Path(scratch := tempfile.mkdtemp(prefix="rehearsal-"))
        if folder.exists() and any(folder.iterdir()) and not scratch and not (folder / CONFIG).exists():
            p.error(f"{folder} is neither empty nor a rehearsal folder")
        report["build"] = build(folder.resolve(), args.shape)
    report["folder"] = str(folder.resolve())
    ok = report.get("build", {}).get("complete", True)
    try:
        if ok and not args.build_only:
            report["steps"] = rehearse(folder, args.repeats, args.pull_sweep)
            ok = all(s["ok"] for s in report["steps"].values())
            report["all_within_limit"] = all(s["within_limit"] for s in report["steps"].values())
    finally:
        if scratch:
            shutil.rmtree(scratch, ignore_errors=True)
            report["folder"] = None
    report["ok"] = ok
    print(json.dumps(report, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
