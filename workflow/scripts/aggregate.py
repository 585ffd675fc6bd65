import sys

sys.stderr = open(snakemake.log[0], "w")

from analysis.store.catalog import Catalog
from analysis.stats.ensemble import records, cube, finished, series_cube
from analysis.present.products import ensemble_dataset
from analysis.store.files import write_atomic

# realizations that failed are left out of the cube and named in it, with the reason
files, table, missing = finished(list(snakemake.input), snakemake.params.table)
analyses = snakemake.params.analyses
series = series_cube(files, records(table)) if "nu_vs_time" in analyses else None
ens = ensemble_dataset(cube(files, table).load(), analyses, series)
ens.attrs["sweep"] = snakemake.wildcards.sweep
ens.attrs["n_missing"] = len(missing)
ens.attrs["missing_realizations"] = "\n".join(missing) if missing else "none"
write_atomic(ens, snakemake.output[0])
Catalog(snakemake.params.catalog).dataset(snakemake.output[0], "ensemble", snakemake.wildcards.sweep, len(files))
