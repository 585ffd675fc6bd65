# Adaptive ensembles (sweep `seeds: {min, max, batch, until}`, analysis/stats/adaptive.py):
# a point runs its first round of seeds; a checkpoint job then reads them and decides
# whether the point needs the next round (the target's standard error not met, fewer
# than `max` seeds, or that round's files already there: a seed once run is kept).
# The job graph grows from those decisions (Snakemake re-evaluates it after each
# checkpoint); `adaptive_point` waits for a point's last round, and the sweep's
# aggregate for all its points.  No loop of our own: a rerun with nothing changed does
# nothing, a tightened target reruns only the (cheap) decisions and then the seeds
# they add, raising `taps` continues every seed that exists.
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


checkpoint adaptive_round:
    input:
        lambda wc: round_files(wc.sweep, wc.apoint, int(wc.k)),
    output:
        ADAPTIVE_ROUND,
    log:
        log("adaptive", "{sweep}", "{akey}", "{apoint}", "round~{k}"),
    localrule: True
    conda:
        "../envs/taprelax.yaml"
    wildcard_constraints:
        sweep=sweeps_of(),
        akey=r"[0-9a-f]{12}",
        apoint=".+",
        k=r"\d+",
    params:
        args=adaptive_round_args,
        catalog=CATALOG,
    shell:
        "{TAPRELAX} adaptive-round {input:q} {params.args} --catalog {params.catalog:q} --out {output:q} > {log:q} 2>&1"


rule adaptive_point:
    input:
        unpack(last_round),
    output:
        ADAPTIVE_POINT,
    log:
        log("adaptive", "{sweep}", "{akey}", "{apoint}", "seeds"),
    localrule: True
    wildcard_constraints:
        sweep=sweeps_of(),
        akey=r"[0-9a-f]{12}",
        apoint=".+",
    shell:
        "cp {input.last:q} {output:q} 2> {log:q}"
