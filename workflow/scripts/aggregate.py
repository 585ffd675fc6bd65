import sys

sys.stderr = open(snakemake.log[0], "w")

from analysis.store.catalog import Catalog
from analysis.stats.ensemble import records, cube, series_cube
from analysis.present.products import ensemble_dataset
from analysis.store.files import write_atomic

files, table, analyses = list(snakemake.input), snakemake.params.table, snakemake.params.analyses
series = series_cube(files, records(table)) if "nu_vs_time" in analyses else None
ens = ensemble_dataset(cube(files, table).load(), analyses, series)
ens.attrs["sweep"] = snakemake.wildcards.sweep
write_atomic(ens, snakemake.output[0])
Catalog(snakemake.params.catalog).dataset(snakemake.output[0], "ensemble", snakemake.wildcards.sweep,
                                          len(snakemake.input))
