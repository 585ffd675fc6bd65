import sys

sys.stderr = open(snakemake.log[0], "w")

from analysis.store.catalog import Catalog
from analysis.store.files import write_text_atomic
from analysis.present.report import write_report

text = write_report(snakemake.params.sweeps, snakemake.output[0], snakemake.params.outputs,
                    Catalog(snakemake.params.catalog, create=False, records=snakemake.params.records),
                    snakemake.params.files, snakemake.params.comparisons,
                    snakemake.params.ensembles)
write_text_atomic(snakemake.output[0], text)
