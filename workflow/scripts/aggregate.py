import sys

sys.stderr = open(snakemake.log[0], "w")

from analysis.store.records import dataset_record
from analysis.stats.ensemble import records, cube, finished, series_cube
from analysis.present.products import ensemble_dataset
from analysis.store.files import write_atomic

# realizations that failed are left out of the cube and named in it, with the reason
files, table = list(snakemake.input), snakemake.params.table
points = None
if snakemake.params.adaptive:   # the realizations each point ran, and what it reached
    from analysis.stats.adaptive import read_points
    points, files = read_points(files)
    table = table.iloc[[snakemake.params.rows[f] for f in files]].reset_index(drop=True)
files, table, missing = finished(files, table)
analyses = snakemake.params.analyses
keys = snakemake.params.scene_keys       # column -> dotted scene key, for the coordinates' names and units
series = series_cube(files, records(table), keys) if "nu_vs_time" in analyses else None
ens = ensemble_dataset(cube(files, table, keys, with_profiles="profiles" in analyses).load(), analyses, series)
ens.attrs["sweep"] = snakemake.wildcards.sweep
if points is not None:
    from analysis.stats.adaptive import point_variables
    ens = point_variables(ens, points, [c for c in table.columns if c != "seed"])
ens.attrs["n_missing"] = len(missing)
ens.attrs["missing_realizations"] = "\n".join(missing) if missing else "none"
write_atomic(ens, snakemake.output[0])
# recorded for the catalog, which the workflow's own process merges (a job never opens it)
dataset_record(snakemake.params.records, snakemake.output[0], "ensemble", snakemake.wildcards.sweep, len(files))
