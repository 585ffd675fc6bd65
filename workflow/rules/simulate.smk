# One job per realization.  The realization file is also kept in
# results/checkpoints/ (not a declared output, so Snakemake never deletes it):
# when a rerun asks for more taps, the job continues from that copy instead of
# starting over, bit for bit equal to a run from scratch.


rule simulate_mc:
    input:
        scene=lambda wc: SWEEPS[wc.sweep].scene_path,
    output:
        REALIZATION,
    log:
        log("simulate", "{sweep}", "{point}"),
    conda:
        "../envs/taprelax.yaml"
    wildcard_constraints:
        sweep=sweeps_of("mc"),
        point=".+",
    params:
        sim=simulate_params,
        checkpoint=CHECKPOINT,
        catalog=CATALOG,
    resources:
        runtime=runtime_minutes,
    shell:
        "taprelax simulate {input.scene} {params.sim[sets]} --seed {params.sim[seed]} "
        "--taps {params.sim[taps]} --out {output} --checkpoint {params.checkpoint} "
        "--catalog {params.catalog} --sweep {wildcards.sweep} --swept '{params.sim[swept]}' "
        "> {log} 2>&1"


use rule simulate_mc as simulate_dem with:
    wildcard_constraints:
        sweep=sweeps_of("dem"),
        point=".+",
