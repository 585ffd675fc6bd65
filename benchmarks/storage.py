"""Storage cost of a long realization on the reference MC scene (N = 3456, 640 profile bins).

A run saves its progress as parts (analysis.store.realization): every
`--save-every` taps the taps since the last save go to a new file with the
state after them; the records stay in memory, and the realization file is
written from them once at the end.  This benchmark does what the runner does,
with synthetic observables (per-tap scalars at every tap, profiles and contact
distributions on the default schedule), up to 10^5 taps, and prints as JSON,
for 10^2, 10^3, 10^4 and 10^5 taps done:

- save_seconds: the median time of the saves around that count (a save must
  cost the same however many taps are done);
- bytes_per_tap: the size of the realization file of that many taps divided by
  the taps (amortised), and write_seconds, the time of that one final write;
- resume_seconds (up to --resume-up-to taps): the one-off cost of a resumed run
  reading all parts back and combining them.

    python benchmarks/storage.py [--taps 100000] [--save-every 100] [--resume-up-to 10000]
"""
import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parent.parent))      # the repo as a fallback: PYTHONPATH (benchmarks/ab.py) wins

from analysis.store import realization as R          # noqa: E402
from analysis.store.profiles import profile_schedule  # noqa: E402
from analysis.config.scene import load                # noqa: E402
from analysis.config.build import observation_params  # noqa: E402
from simcore.observables import MAX_CONTACTS      # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
MC_DIAGNOSTICS = {"mc_steps": ("1", ""), "mc_acceptance": ("1", ""), "mc_delta": ("d", ""),
                  "mc_checks": ("1", ""), "mc_budget_hit": ("1", "")}


def synthetic_record(k, rng, bins, kept):
    """What the runner records after tap k, with plausible values (noise compresses as real data does)."""
    nu = 0.6 + 0.03 * (1 - np.exp(-k / 3000.0)) + 1e-3 * rng.standard_normal()
    rec = {"nu": nu, "nu_global": nu - 0.05, "height": 22.0 + 0.01 * rng.standard_normal(),
           "potential_energy": 10.5 + 0.01 * rng.standard_normal(), "coordination": 5.9 + 0.05 * rng.standard_normal(),
           "floor_contacts": int(100 + rng.integers(0, 20)), "n_bar_outside": 0.0,
           "wall_time": 1.5 + 0.1 * rng.random(), "mc_steps": int(1.9e7 + rng.integers(0, 10**6)),
           "mc_acceptance": 0.019 + 1e-3 * rng.random(), "mc_delta": 0.05 * rng.random(),
           "mc_checks": int(rng.integers(5, 30)), "mc_budget_hit": 0}
    if kept(k):
        shape = np.clip(np.sin(np.linspace(0, 60, bins)) ** 2 * 0.9, 0, None)
        rec["nu_profile"] = shape + 0.01 * rng.standard_normal(bins)
        rec["n_bar"] = rec["nu_profile"] / rec["nu_profile"].sum()
        dist = rng.random(MAX_CONTACTS)
        rec["coordination_distribution"] = dist / dist.sum()
    return rec


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--taps", type=int, default=100_000)
    ap.add_argument("--save-every", type=int, default=100,
                    help="taps per save (what a run's checkpoint interval holds)")
    ap.add_argument("--resume-up-to", type=int, default=10_000, help="time the resume (read all parts) up to here")
    args = ap.parse_args()
    scene = load(ROOT / "config" / "scenes" / "mc_reference.yaml")
    scene["taps"] = args.taps
    obs = observation_params(scene)
    bins = len(obs.bin_centres)
    kept = profile_schedule(scene)
    rng = np.random.default_rng(0)
    positions = rng.random((scene["n_particles"], 3)) * [12.0, 22.0, 12.0]
    marks = [m for m in (100, 1_000, 10_000, 100_000) if m <= args.taps]
    results, saves, parts, records = [], [], [], []

    def dataset(recs, first):
        return R.build_dataset(scene, 0, recs, obs.bin_centres, positions, {}, {"position": positions},
                               MC_DIAGNOSTICS, args.taps, first_tap=first)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t_all = time.perf_counter()
        first = 0
        while first <= args.taps:
            last = min(first + args.save_every - 1, args.taps) if first else min(args.save_every, args.taps)
            new = [synthetic_record(k, rng, bins, kept) for k in range(first, last + 1)]
            records += new
            positions += 1e-3 * rng.standard_normal(positions.shape)
            path = tmp / f"taps~{first}-{last}.nc"
            t0 = time.perf_counter()
            R.write_realization(dataset(new, first), path)          # the save: only the new taps
            saves.append(time.perf_counter() - t0)
            parts.append(path)
            for m in marks:
                if first <= m <= last:
                    out = tmp / f"final_{m}.nc"
                    t0 = time.perf_counter()
                    R.write_realization(dataset(records, 0), out)   # the final write, from memory
                    write_s = time.perf_counter() - t0
                    row = {"taps": m, "bytes_per_tap": os.path.getsize(out) / (last + 1),
                           "file_bytes": os.path.getsize(out), "save_seconds": float(np.median(saves[-5:])),
                           "write_seconds": write_s, "parts": len(parts)}
                    if m <= args.resume_up_to:
                        t0 = time.perf_counter()
                        R.combine([R.open_realization(p) for p in parts])
                        row["resume_seconds"] = time.perf_counter() - t0
                    with R.open_realization(out) as ds:
                        row["profile_taps"] = int(ds.sizes["profile_tap"])
                    out.unlink()
                    results.append(row)
                    print(json.dumps(row), file=sys.stderr, flush=True)
            first = last + 1
        total = time.perf_counter() - t_all
    print(json.dumps({"benchmark": "storage", "scene": "config/scenes/mc_reference.yaml", "n_particles": scene["n_particles"],
                      "profile_bins": bins, "save_every_taps": args.save_every, "saves": len(saves),
                      "median_save_seconds": float(np.median(saves)), "wall_seconds": total,
                      "results": results}, indent=1))


if __name__ == "__main__":
    main()
