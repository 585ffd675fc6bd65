"""The smoke sweep through the SLURM executor on a real single-node cluster, compared with a local run.

The single-job realizations (smoke_dilation, 4 seeds) are batched three to a
SLURM job (job group "simulate"): 2 group jobs, each asking for the sum of its
realizations' time limits; the chained smoke sweep's segments stay one job each.

Marked `slurm`; it needs Debian's slurm-wlm and munge and root (CI installs them).
Outside CI it is skipped when they are missing; in CI (CI=true) their absence is a failure."""
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import xarray as xr

from slurm_cluster import available, slurm_cluster
from test_realization import assert_same_realization
from test_workflow import copy_scenes, write_sweep
import yaml

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slurm


def _run(workdir, env, *extra):
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(workdir),
           "--configfile", str(workdir / "sweep.yaml"), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    return proc


def test_smoke_sweep_on_slurm_equals_a_local_run(tmp_path, monkeypatch):
    if not available():
        if os.environ.get("CI"):
            pytest.fail("CI must install slurm-wlm and munge (see .ci/run)")
        pytest.skip("slurm-wlm / munge not installed or not root")
    local, cluster = tmp_path / "local", tmp_path / "cluster"
    n_grouped, k = 4, 3
    for d in (local, cluster):
        copy_scenes(d)
        write_sweep(d)
        cfg = yaml.safe_load((d / "sweep.yaml").read_text())
        cfg["sweeps"]["smoke_dilation"]["seeds"] = n_grouped
        (d / "sweep.yaml").write_text(yaml.safe_dump(cfg))
    # the realizations only (the analyses are tested locally in test_workflow); on the cluster
    # also one ensemble, so that a post-processing rule runs as a SLURM job too
    from analysis.config.sweep import load_sweeps
    from analysis.run.cost import seconds_per_tap, slurm_runtime_minutes
    monkeypatch.chdir(cluster)                     # the scene paths are relative to the working directory
    sweeps = load_sweeps(yaml.safe_load((cluster / "sweep.yaml").read_text()), seconds_per_tap)
    targets = [f"results/realizations/{name}/{p}.nc" for name, sw in sweeps.items() for p in sw.scenes]
    # the local run: each realization by the command line in this process (one uninterrupted
    # run equals its chained segments bit for bit: test_workflow), cheaper than a second workflow
    from analysis.cli import main
    for name, sw in sweeps.items():
        for p in sw.scenes:
            out = local / f"results/realizations/{name}/{p}.nc"
            out.parent.mkdir(parents=True, exist_ok=True)
            assert main(["simulate", str(local / sw.scene_path), *(a for s in sw.sets[p] for a in ("--set", s)),
                         "--seed", str(sw.seeds[p]), "--taps", str(sw.taps), "--out", str(out)]) == 0
    with slurm_cluster(tmp_path / "slurm") as env:
        proc = _run(cluster, env, "--workflow-profile", str(ROOT / "workflow" / "profiles" / "slurm"),
                    "--slurm-no-account", "--slurm-status-command", "squeue",
                    "--slurm-init-seconds-before-status-checks", "1", "--seconds-between-status-checks", "1",
                    "--group-components", f"simulate={k}",
                    "--jobs", "4", "--latency-wait", "5",       # one-value options before the targets
                    *targets, "results/datasets/smoke/ensemble.nc")
        jobs = subprocess.run(["squeue", "-h"], env=env, capture_output=True, text=True).stdout
        assert jobs.strip() == ""                     # nothing left on the cluster
        completed = (tmp_path / "slurm" / "log" / "jobcomp.txt").read_text()
    # every SLURM job the run submitted, from Snakemake's log, and the time limit the scheduler recorded
    submitted = re.findall(r"submitted with SLURM jobid (\d+) \(log: (\S+)\)", proc.stdout + proc.stderr)
    limit = {m.group(1): m.group(2) for m in re.finditer(r"JobId=(\d+) .*?TimeLimit=(\S+)", completed)}
    assert len(limit) == len(submitted)            # every submitted job ran and finished
    groups = [j for j, log in submitted if "/group_simulate_" in log]      # group_<id>_<rules>/
    segments = [j for j, log in submitted if "/rule_simulate_mc/" in log]
    assert len(groups) == math.ceil(n_grouped / k) == 2       # 4 realizations in 2 SLURM jobs
    assert len(segments) == 4 * 2                             # chained: each segment its own job
    one = {slurm_runtime_minutes(sc, 0, 2) for sc in sweeps["smoke_dilation"].scenes.values()}
    assert len(one) == 1
    single = one.pop()                                       # the time limit of one realization's job
    minutes = sorted(_minutes(limit[j]) for j in groups)
    assert minutes == [single * (n_grouped - k), single * k]  # time limits summed per group
    a = sorted((local / "results" / "realizations").rglob("*.nc"))
    b = sorted((cluster / "results" / "realizations").rglob("*.nc"))
    assert [p.relative_to(local) for p in a] == [p.relative_to(cluster) for p in b] and len(a) == 4 + n_grouped
    for x, y in zip(a, b):
        assert_same_realization(x, y)
    with xr.open_dataset(cluster / "results/datasets/smoke/ensemble.nc") as ens:
        assert ens["nu"].sizes["seed"] == 2 and ens["nu"].notnull().all()


def _minutes(limit):
    """A SLURM time limit ([D-]HH:MM:SS or minutes) in minutes."""
    if limit.isdigit():
        return int(limit)
    days, _, hms = limit.rpartition("-")
    h, m, sec = (int(x) for x in hms.split(":"))
    return (int(days or 0) * 24 + h) * 60 + m + round(sec / 60)
