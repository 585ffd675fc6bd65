"""Side-by-side timing of two source trees, runs alternating A, B, A, B, ...

Each round runs one benchmark script of *this* tree once per tree, with
PYTHONPATH set to that tree (so `simcore` comes from it), and collects the JSON
it prints.  Alternating the trees in one invocation spreads the drift of a
shared machine over both.  Prints one JSON document: every round of both trees
and, for each numeric field given with --field, median and range per tree.

    python benchmarks/ab.py --a OLD_TREE --b NEW_TREE --rounds 4 \
        --field seconds_per_tap.median --field trial_moves_per_second.median \
        -- benchmarks/mc_throughput.py --runs 1 --bed poured.npy
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path


def field(doc, dotted):
    for key in dotted.split("."):
        doc = doc[int(key)] if isinstance(doc, list) else doc[key]     # cases.0.floor_at_rest.median
    return doc


def run(tree, script_args):
    env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
    out = subprocess.run([sys.executable, *script_args], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, help="tree A (the baseline)")
    ap.add_argument("--b", required=True, help="tree B")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--field", action="append", default=[], help="dotted numeric field to summarise")
    ap.add_argument("script", nargs=argparse.REMAINDER, help="-- script and its arguments")
    args = ap.parse_args(argv)
    script = [s for s in args.script if s != "--"]
    rounds = {"a": [], "b": []}
    for r in range(args.rounds):
        for name in (("a", "b") if r % 2 == 0 else ("b", "a")):
            rounds[name].append(run(getattr(args, name), script))
            print(f"round {r} {name} done", file=sys.stderr, flush=True)
    out = {"a": args.a, "b": args.b, "script": script, "summary": {}, "rounds": rounds}
    for f in args.field:
        s = {}
        for name in ("a", "b"):
            v = [field(doc, f) for doc in rounds[name]]
            s[name] = {"median": statistics.median(v), "min": min(v), "max": max(v), "runs": v}
        s["b_over_a_median"] = s["b"]["median"] / s["a"]["median"]
        out["summary"][f] = s
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
