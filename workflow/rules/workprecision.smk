# Work-precision studies (config/workprecision.yaml): error against wall time for the DEM
# integrator, the MC settle criterion and ensemble size; tables (netCDF, CSV), figures and
# summary.yaml under results/workprecision/.


rule workprecision:
    input:
        workprecision_scenes(),
    output:
        summary=WORKPRECISION_SUMMARY,
    log:
        log("workprecision"),
    conda:
        "../envs/taprelax.yaml"
    params:
        outdir=lambda wc, output: os.path.dirname(output.summary),
    script:
        "../scripts/workprecision.py"
