# The catalog is written by the jobs themselves (running -> complete/failed);
# this last step re-checks every complete row against its file and exports the
# table for people to read.


rule register:
    input:
        all_realizations(),
        ensemble_files(),
    output:
        CATALOG_CSV,
    log:
        log("register"),
    conda:
        "../envs/taprelax.yaml"
    params:
        taprelax=TAPRELAX,
        catalog=CATALOG,
    shell:
        "{params.taprelax} catalog --db {params.catalog:q} --sync --format csv > {output:q} 2> {log:q}"
