# Jobs write records (results/records/), never the catalog; this last step, a
# local job, merges them into the catalog, re-checks every complete row against
# its file and exports the table for people to read.


rule register:
    input:
        all_realizations(),
        ensemble_files(),
    output:
        CATALOG_CSV,
    log:
        log("register"),
    localrule: True
    conda:
        "../envs/taprelax.yaml"
    params:
        taprelax=TAPRELAX,
        catalog=CATALOG,
        records=RECORDS,
    shell:
        "{params.taprelax} catalog --db {params.catalog:q} --records {params.records:q} --sync --format csv "
        "> {output:q} 2> {log:q}"
