"""Resuming a run from many saved parts.

Builds a run of the tiny MC scene (`.test/config/scenes/mc_tiny.yaml`) whose progress
was saved after every tap (`checkpoint_seconds=0`, as `--checkpoint-seconds 0` does):
`--parts` parts `<out>.parts/taps~A-B.nc`, as a killed job leaves them.  Then, for each
source tree (`--tree`, default this one), on a fresh copy of those parts, it times

    taprelax simulate mc_tiny.yaml --seed S --taps PARTS+NEW --out OUT --resume

as a separate process: resume_seconds, from the start of the process to the end of its
first new tap (said on stderr when TAPRELAX_TAP_TIMES is set; null for a tree that does
not say it), and finish_seconds, to the process's exit with the output written and the
parts removed.  It checks that the output equals an uninterrupted run, and prints JSON.

    python benchmarks/resume_parts.py [--parts 1000] [--new-taps 1] [--rounds 3] [--tree DIR ...] [--saved DIR]
"""
import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT))      # the repo as a fallback: PYTHONPATH wins

SCENE = ROOT / ".test" / "config" / "scenes" / "mc_tiny.yaml"


def build_parts(folder, parts, seed):
    """A run of taps 0..parts saved after every tap: `parts` part files; returns the output path."""
    from analysis.config.scene import load
    from analysis.run.realization import Realization
    out = folder / "r.nc"
    r = Realization(dict(load(str(SCENE)), seed=seed, taps=parts), seed, parts, out)
    r.run(checkpoint_seconds=0.0)
    r.save_part()
    return out


def resume(tree, parts_folder, out, taps, seed):
    """(seconds to the end of the first new tap or None, seconds to exit) of one resume."""
    if out.exists():
        out.unlink()
    dest = Path(f"{out}.parts")
    shutil.rmtree(dest, ignore_errors=True)
    shutil.copytree(parts_folder, dest)
    env = dict(os.environ, PYTHONPATH=str(tree), TAPRELAX_TAP_TIMES="1")
    cmd = [sys.executable, "-m", "analysis.cli", "simulate", str(SCENE), "--seed", str(seed), "--taps", str(taps),
           "--out", str(out), "--resume"]
    t0 = time.time()
    proc = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True)
    t_end = time.time()
    if proc.returncode != 0:
        raise SystemExit(f"resume failed ({proc.returncode}): {proc.stderr.strip()}")
    first_new = None
    for line in proc.stderr.splitlines():
        if line.startswith("taprelax: tap ") and " done at " in line:
            first_new = float(line.rsplit(" ", 1)[1]) - t0
            break
    return first_new, t_end - t0


VERSIONED = ("code_version", "source", "history", "cost__wall_time_total")


def differences(a, b):
    """The variables (but wall_time) and attributes (but the code's and libraries' versions)
    in which two realization files differ."""
    import numpy as np
    from analysis.store.realization import open_realization
    da, db = open_realization(a), open_realization(b)
    diff = sorted(set(da.variables) ^ set(db.variables))
    diff += [v for v in set(da.variables) & set(db.variables) if v != "wall_time" and
             (da[v].dtype != db[v].dtype or da[v].values.tobytes() != db[v].values.tobytes())]
    diff += [k for k in set(da.attrs) | set(db.attrs) if k not in VERSIONED and not k.startswith("version__")
             and not np.array_equal(np.asarray(da.attrs.get(k)), np.asarray(db.attrs.get(k)))]
    return diff


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", type=int, default=1000, help="saved parts to resume from")
    ap.add_argument("--new-taps", type=int, default=1, help="taps the resumed run adds")
    ap.add_argument("--rounds", type=int, default=3, help="resumes per tree (the median is reported)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--saved", help="a parts folder built before with the same --parts and --seed (not built again)")
    ap.add_argument("--tree", action="append", default=[], help="source tree to time (repeatable; default: this one)")
    args = ap.parse_args()
    trees = [Path(t).resolve() for t in args.tree] or [ROOT]
    with tempfile.TemporaryDirectory(prefix="taprelax-resume-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        (tmp / "saved").mkdir()
        if args.saved:              # the parts of an earlier build (of this scene, --seed and --parts)
            shutil.copytree(args.saved, tmp / "saved" / "r.nc.parts")
            saved = tmp / "saved" / "r.nc"
        else:
            saved = build_parts(tmp / "saved", args.parts, args.seed)
        build_seconds = time.perf_counter() - t0
        n_parts = len(list(Path(f"{saved}.parts").glob("taps~*.nc")))
        taps = args.parts + args.new_taps
        from analysis.config.scene import load
        from analysis.run.realization import simulate
        reference = tmp / "uninterrupted.nc"
        simulate(dict(load(str(SCENE)), seed=args.seed, taps=taps), args.seed, taps, reference)
        results = {}
        for tree in trees:
            out = tmp / "run" / "r.nc"
            out.parent.mkdir(exist_ok=True)
            rounds = [resume(tree, Path(f"{saved}.parts"), out, taps, args.seed) for _ in range(args.rounds)]
            same = differences(reference, out)
            if same:
                raise SystemExit(f"{tree}: the resumed output differs from an uninterrupted run: {same}")
            firsts = [r[0] for r in rounds if r[0] is not None]
            results[str(tree)] = {
                "resume_seconds": {"median": statistics.median(firsts), "all": firsts} if firsts else None,
                "finish_seconds": {"median": statistics.median(r[1] for r in rounds), "all": [r[1] for r in rounds]},
                "equals_uninterrupted_run": True}
    print(json.dumps({"scene": str(SCENE.relative_to(ROOT)), "parts": n_parts, "new_taps": args.new_taps,
                      "build_seconds": build_seconds, "load_average": os.getloadavg(), "trees": results}, indent=2))


if __name__ == "__main__":
    main()
