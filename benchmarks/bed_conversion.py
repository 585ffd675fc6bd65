"""The change of the bulk solids fraction nu that making DEM beds admissible hard-sphere
starts causes (simcore.packings.push_apart, docs/MODELS.md "Beds across models").

    python benchmarks/bed_conversion.py DEM_REALIZATION.nc [...]

Every recorded bed of every file (snapshots and the final positions) is converted; prints
JSON: per bed the largest overlap, the passes, nu before and after (the file's own
observation rule), and the mean and worst change over all beds."""
import json
import sys

import numpy as np

from analysis.config.build import observation_params
from analysis.store import reading
from simcore.mc import overlap_report
from simcore.observables import observe
from simcore.packings import push_apart


def beds(path):
    """(tap, positions in d) of every bed the file records: its snapshots, then its last tap."""
    ds = reading.read_dataset(path)
    for t in reading.snapshot_taps(ds):
        yield int(t), reading.snapshot_positions(ds, t).astype(np.float64)
    yield reading.taps_done(ds), reading.final_positions(ds).astype(np.float64)


def main(paths):
    rows = []
    for path in paths:
        scene = reading.recorded_scene(path)
        obs = observation_params(scene)
        seen = set()
        for tap, pos in beds(path):
            if tap in seen:
                continue
            seen.add(tap)
            out, passes, largest = push_apart(pos, obs.lx, obs.lz)
            before, after = observe(pos, obs, 0.0)["nu"], observe(out, obs, 0.0)["nu"]
            dmin, ymin = overlap_report(out, obs.lx, obs.lz)
            rows.append({"file": str(path), "tap": tap, "n": len(pos), "largest_overlap": largest, "passes": passes,
                         "nu_before": before, "nu_after": after, "nu_change": after - before,
                         "max_displacement": float(np.abs(out - pos).max()), "min_distance_after": dmin,
                         "lowest_centre_after": ymin})
    change = np.array([r["nu_change"] for r in rows])
    print(json.dumps({"beds": rows, "n_beds": len(rows), "nu_change_mean": float(change.mean()),
                      "nu_change_worst": float(change[np.argmax(np.abs(change))]),
                      "largest_overlap_max": max(r["largest_overlap"] for r in rows)}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
