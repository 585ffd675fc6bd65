# The functions of the adaptive rules (adaptive.smk): the files of a point's rounds,
# the decision's arguments, and the last round found by following the decisions.
import json

import yaml


def round_files(sweep, apoint, k):
    """The realization files of rounds 0..k of an adaptive point."""
    sw = SWEEPS[sweep]
    seeds = [s for r in sw.rounds()[: k + 1] for s in r]
    return [REALIZATION.format(sweep=sweep, point=sw.points[apoint][s]) for s in seeds]


def point_values(sweep, apoint):
    """{column: value} of the swept keys at an adaptive point."""
    sw = SWEEPS[sweep]
    pattern = next(iter(sw.points[apoint].values()))
    row = sw.table.iloc[list(sw.scenes).index(pattern)]
    return {c: (row[c].item() if hasattr(row[c], "item") else row[c]) for c in sw.swept}


def next_round_files(wc):
    sw, k = SWEEPS[wc.sweep], int(wc.k)
    if k + 1 >= len(sw.rounds()):
        return []
    return [REALIZATION.format(sweep=wc.sweep, point=sw.points[wc.apoint][s]) for s in sw.rounds()[k + 1]]


def last_round(wc):
    """The decision file of a point's last round, found by following its decisions (each a
    checkpoint: Snakemake runs it, then calls this again)."""
    sw = SWEEPS[wc.sweep]
    for k in range(len(sw.rounds())):
        path = checkpoints.adaptive_round.get(sweep=wc.sweep, akey=wc.akey, apoint=wc.apoint, k=k).output[0]
        with open(path) as fh:
            if not yaml.safe_load(fh)["more"]:
                return {"last": path, "realizations": round_files(wc.sweep, wc.apoint, k)}
    raise WorkflowError(f"{wc.sweep} {wc.apoint}: the last round still asks for more seeds")


def adaptive_round_args(wc):
    """The decision's command-line arguments, every value quoted for the shell."""
    sw, q = SWEEPS[wc.sweep], shlex.quote
    args = [f"--until {q(json.dumps(sw.adaptive['until'], sort_keys=True))}", f"--max {int(sw.adaptive['max'])}",
            "--next " + " ".join(q(f) for f in next_round_files(wc)), f"--round {int(wc.k)}",
            f"--sweep {q(wc.sweep)}", f"--point {q(wc.apoint)}",
            f"--point-values {q(json.dumps(point_values(wc.sweep, wc.apoint)))}"]
    return " ".join(args)
