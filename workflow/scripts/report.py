import sys

sys.stderr = open(snakemake.log[0], "w")

from pathlib import Path

from analysis.store.catalog import Catalog
from analysis.present.report import write_report

text = write_report(snakemake.params.sweeps, "results", Catalog(snakemake.params.catalog), snakemake.params.files,
                    snakemake.params.comparisons)
out = Path(snakemake.output[0])
tmp = out.with_name(out.name + ".tmp")
tmp.write_text(text)
tmp.replace(out)
