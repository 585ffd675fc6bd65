# Adaptive ensembles (sweep `seeds: {min, max, batch, until}`, analysis/stats/adaptive.py):
# a point runs its first round of seeds; a checkpoint job then reads them and decides
# whether the point needs the next round (the target's standard error not met, fewer
# than `max` seeds, or that round's files already there: a seed once run is kept).
# The job graph grows from those decisions (Snakemake re-evaluates it after each
# checkpoint); `adaptive_point` waits for a point's last round, and the sweep's
# aggregate for all its points.  No loop of our own: a rerun with nothing changed does
# nothing, a tightened target reruns only the (cheap) decisions and then the seeds
# they add, raising `taps` continues every seed that exists.  The functions these
# rules call are in adaptive_common.smk.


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
        taprelax=TAPRELAX,
        args=adaptive_round_args,
        records=RECORDS,
    shell:
        "{params.taprelax} adaptive-round {input:q} {params.args} --records {params.records:q} --out {output:q} > {log:q} 2>&1"


rule adaptive_point:
    input:
        unpack(last_round),
    output:
        ADAPTIVE_POINT,
    log:
        log("adaptive", "{sweep}", "{akey}", "{apoint}", "seeds"),
    localrule: True
    conda:
        "../envs/taprelax.yaml"
    wildcard_constraints:
        sweep=sweeps_of(),
        akey=r"[0-9a-f]{12}",
        apoint=".+",
    shell:
        "cp {input.last:q} {output:q} 2> {log:q}"
