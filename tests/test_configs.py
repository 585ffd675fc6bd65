"""Every shipped configuration (and the test configuration in .test/) is a working front
door: Snakemake builds its job graph (`snakemake -n`) and schedules as many realizations
as `taprelax plan` counts."""
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from analysis.run.cost import plan

ROOT = Path(__file__).resolve().parent.parent
# the shipped configs and the test configs, as paths relative to the repository root
CONFIGS = sorted(p.relative_to(ROOT).as_posix()
                 for p in [*(ROOT / "config").glob("*.yaml"), *(ROOT / ".test" / "config").glob("*.yaml")])


def job_stats(output):
    """{rule: jobs} from the 'Job stats' table of a dry run."""
    if "Nothing to be done" in output:
        return {}
    block = output.split("Job stats:")[1].split("\n\n")[0]
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\w+)\s+(\d+)$", block, re.M)
            if m.group(1) not in ("total", "job")}


def dry_run(tmp_path, name, *extra):
    """`snakemake -n` of the config `name` (a path relative to the repository root) in a
    copy of config/ and .test/ under tmp_path; its output."""
    for folder in ("config", ".test"):
        shutil.copytree(ROOT / folder, tmp_path / folder)
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-n", "-s", str(ROOT / "Snakefile"),
                           "-d", str(tmp_path), "--configfile", str(tmp_path / name), *extra],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, f"snakemake -n refused {name}:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}"
    return proc


@pytest.mark.parametrize("name", CONFIGS)
def test_shipped_config_builds_its_job_graph(name, tmp_path):
    proc = dry_run(tmp_path, name)
    stats = job_stats(proc.stdout + proc.stderr)
    assert stats, f"{name} schedules no job"
    if name == "config/workprecision.yaml":
        assert stats.get("workprecision") == 1
        return
    import os
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        table = plan(name, db=None)
    finally:
        os.chdir(cwd)
    simulated = stats.get("simulate_mc", 0) + stats.get("simulate_dem", 0)
    assert simulated == int(table["jobs"].sum()), (stats, table)          # one job per segment
    assert stats.get("realization", 0) == int(table["realizations"].sum()), (stats, table)


def test_realizations_linked_through_a_bed_are_not_grouped(tmp_path):
    """`--group-components simulate=k` batches single-segment realizations, but never one
    that takes its bed from another sweep or gives one (the group would hold jobs linked
    through the realization rule outside it)."""
    import yaml
    name = "config/reproduce_small.yaml"
    sweeps = yaml.safe_load((ROOT / name).read_text())["sweeps"]
    linked = {n for n, s in sweeps.items() if (s.get("initial") or {}).get("from_sweep")}
    linked |= {sweeps[n]["initial"]["from_sweep"] for n in linked}
    assert linked, f"{name} no longer links sweeps through beds"
    proc = dry_run(tmp_path, name, "--group-components", "simulate=4", "--cores", "1")
    # a job inside a group job is printed indented under "Group job simulate"
    jobs = re.findall(r"^( *)rule simulate_(?:mc|dem):\n\s+input:.*\n\s+output: results/segments/([^/]+)/",
                      proc.stdout, re.M)
    assert jobs
    grouped = {sweep for indent, sweep in jobs if indent}
    alone = {sweep for indent, sweep in jobs if not indent}
    assert grouped and not grouped & linked, grouped
    assert linked <= alone


@pytest.mark.parametrize("name", CONFIGS)
def test_taprelax_plan_answers_for_every_shipped_config(name, tmp_path, monkeypatch, capsys):
    """`taprelax plan CONFIG`, as the README and config/README.md show it, exits 0 on every
    shipped configuration and prints no internal error (a work-precision configuration has
    no sweeps to estimate, and says so)."""
    from analysis.cli import main
    for folder in ("config", ".test"):
        shutil.copytree(ROOT / folder, tmp_path / folder)
    monkeypatch.chdir(tmp_path)
    assert main(["plan", name]) in (0, None)
    out = capsys.readouterr()
    assert "internal error" not in out.out + out.err
    assert ("no sweeps" in out.out) if name == "config/workprecision.yaml" else ("core-hours" in out.out)
