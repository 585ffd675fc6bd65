# A realization runs as a chain of jobs, one per segment (config `segment`; one
# segment when it is absent): each writes the taps first..last of its segment
# and the state after them to results/segments/, continuing from the segment
# before.  Segment files are outputs of finished jobs, so Snakemake never deletes
# them when a later segment fails; a rerun continues from the last finished one,
# and a killed job from the progress it saved (its .parts folder).  Raising
# `taps` adds segments (or lengthens the last, continuing from its old file).
# `realization` combines the segments into results/realizations/, bit for bit
# one uninterrupted run.  A run that fails is written with status "failed" and
# its reason, so the rest of the sweep goes on; the next run retries it.
# Jobs write records (results/records/), never the catalog: the workflow's own
# process merges them (common.smk).
# On a cluster, realizations of one segment form the job group "simulate": the
# SLURM profile batches k of them into one cluster job (see its group-components).


rule simulate_mc:
    input:
        scene=lambda wc: SWEEPS[wc.sweep].scene_path,
        previous=previous_segment,
        bed=twin_bed,
    output:
        SEGMENT,
    log:
        log("simulate", "{sweep}", "{point}", "taps~{first}-{last}"),
    conda:
        "../envs/taprelax.yaml"
    wildcard_constraints:
        sweep=sweeps_of("mc"),
        point=".+",
        first=r"\d+",
        last=r"\d+",
    group:
        simulate_group
    params:
        taprelax=TAPRELAX,
        args=simulate_args,
        attempt=failures_of,
    resources:
        runtime=runtime_minutes,
        realization_taps=lambda wc: SWEEPS[wc.sweep].taps,   # for the catalog; a resource, not a rerun trigger
    shell:
        "{params.taprelax} segment {input.scene:q} {params.args} --realization-taps {resources.realization_taps:q} "
        "--out {output:q} > {log:q} 2>&1"


use rule simulate_mc as simulate_dem with:
    wildcard_constraints:
        sweep=sweeps_of("dem"),
        point=".+",
        first=r"\d+",
        last=r"\d+",


rule realization:
    input:
        lambda wc: segment_files(wc.sweep, wc.point),
    output:
        REALIZATION,
    log:
        log("realization", "{sweep}", "{point}"),
    localrule: True
    conda:
        "../envs/taprelax.yaml"
    wildcard_constraints:
        sweep=sweeps_of(),
        point=".+",
    params:
        taprelax=TAPRELAX,
        records=RECORDS,
        sweep=lambda wc: wc.sweep,
        swept=lambda wc: ",".join(SWEEPS[wc.sweep].keys.values()),
        damaged=lambda wc: str(Path(REALIZATION.format(sweep=wc.sweep, point=wc.point)).resolve()) in DAMAGED,
    shell:
        "{params.taprelax} combine {input:q} --out {output:q} --records {params.records:q} --sweep {params.sweep:q} "
        "--swept={params.swept:q} > {log:q} 2>&1"
