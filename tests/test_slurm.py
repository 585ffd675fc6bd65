"""The workflow through the SLURM executor on a real single-node cluster.

The smoke sweep, compared with a local run: the single-job realizations
(smoke_dilation, 4 seeds) are batched three to a SLURM job (job group
"simulate"): 2 group jobs, each asking for the sum of its realizations' time
limits; the chained smoke sweep's segments stay one job each.

A segment killed at its time limit: the scheduler's SIGTERM reaches the
segment's process through the job's Snakemake and srun, the process saves its
completed taps before KillWait runs out, and the rerun continues them bit for
bit; the rerun's jobs ask for twice their estimate plus 10 minutes and use less.

Marked `slurm`; it needs Debian's slurm-wlm and munge and root (CI installs them).
Outside CI it is skipped when they are missing; in CI (CI=true) their absence is a failure.
The rule of the time request itself is tested without a cluster."""
import math
import os
import re
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from slurm_cluster import KILL_WAIT, available, slurm_cluster
from test_realization import assert_same_realization
from test_workflow import copy_scenes, write_sweep
import yaml

ROOT = Path(__file__).resolve().parent.parent

# the executor plugin on the test cluster: no accounting (squeue for the status), quick polls
SLURM_OPTIONS = ("--workflow-profile", str(ROOT / "workflow" / "profiles" / "slurm"),
                 "--slurm-no-account", "--slurm-status-command", "squeue",
                 "--slurm-init-seconds-before-status-checks", "1", "--seconds-between-status-checks", "1")


def _need_slurm():
    if not available():
        if os.environ.get("CI"):
            pytest.fail("CI must install slurm-wlm and munge (see .ci/run)")
        pytest.skip("slurm-wlm / munge not installed or not root")


def _run(workdir, env, *extra, ok=True):
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(workdir),
           "--configfile", str(workdir / "sweep.yaml"), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert (proc.returncode == 0) == ok, proc.stdout[-4000:] + proc.stderr[-4000:]
    return proc


@pytest.mark.slurm
def test_smoke_sweep_on_slurm_equals_a_local_run(tmp_path, monkeypatch):
    _need_slurm()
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
        proc = _run(cluster, env, *SLURM_OPTIONS, "--group-components", f"simulate={k}",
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


# the killed segment: enough taps for WORK_SECONDS at this machine's rate, far beyond its 1-minute
# limit (SLURM checks limits every 30 s: the kill comes 60-90 s after the start), so that the
# scheduler stops it and the rerun finishes the rest
WORK_SECONDS = 120.0
LIMIT_MINUTES = 1
SCENE = ".test/config/scenes/mc_tiny.yaml"


def _seconds_per_tap(workdir):
    """This machine's wall time per tap of the tiny MC scene, on the fast side (the 10th
    percentile of a short local run's taps: a busy machine's mean would size the killed
    segment too short for a calmer moment)."""
    out = workdir / "rate.nc"
    subprocess.run([sys.executable, "-m", "analysis.cli", "simulate", SCENE, "--seed", "1", "--taps", "200",
                    "--out", str(out)], cwd=workdir, check=True, capture_output=True)
    with xr.open_dataset(out) as ds:
        return float(np.percentile(ds["wall_time"].values[1:], 10))


def _jobs(jobcomp):
    """{job id: {field: value}} of the scheduler's job-completion file."""
    jobs = {}
    for line in jobcomp.splitlines():
        fields = dict(re.findall(r"(\w+)=(\S*)", line))
        jobs[fields["JobId"]] = fields
    return jobs


def _used_seconds(job):
    """A finished job's wall time, s (from its StartTime and EndTime)."""
    start, end = (datetime.fromisoformat(job[k]) for k in ("StartTime", "EndTime"))
    return (end - start).total_seconds()


def _first_tap(path):
    """The first tap of a part or segment file, from its name taps~A-B.nc."""
    return int(Path(path).name.split("~")[1].split("-")[0])


def _segment_jobs(proc):
    """{SLURM job id: (first, last)} of the segment jobs a Snakemake run submitted."""
    found = re.findall(r"submitted with SLURM jobid (\d+) \(log: \S+/rule_simulate_mc/\S+_(\d+)_(\d+)/\d+\.log\)",
                       proc.stdout + proc.stderr)
    return {j: (int(a), int(b)) for j, a, b in found}


@pytest.mark.slurm
@pytest.mark.slow        # about 5 minutes: a job must outlive its 1-minute limit, and the rerun finish it
def test_a_segment_killed_at_its_time_limit_continues_bit_for_bit(tmp_path, monkeypatch):
    _need_slurm()
    work = tmp_path / "cluster"
    copy_scenes(work)
    seconds_per_tap = _seconds_per_tap(work)
    taps = max(2000, math.ceil(WORK_SECONDS / seconds_per_tap))
    # chained: the long segment 0..taps-1, killed, and a last one of one tap that continues from it
    sweep = {"scene": SCENE, "sweep": {"tap.gamma": [0.25]}, "seeds": 1, "taps": taps,
             "segment": {"taps": taps - 1}, "analyses": ["nu_vs_tap"]}
    (work / "sweep.yaml").write_text(yaml.safe_dump({"sweeps": {"limit": sweep}}))
    from analysis.config.sweep import load_sweeps
    from analysis.run.cost import seconds_per_tap as estimate, segment_seconds, slurm_runtime_minutes
    monkeypatch.chdir(work)
    sw = load_sweeps(yaml.safe_load((work / "sweep.yaml").read_text()), estimate)["limit"]
    (point, scene), = sw.scenes.items()
    assert sw.segments[point] == [(0, taps - 1), (taps, taps)]
    target = f"results/realizations/limit/{point}.nc"
    segment = work / f"results/segments/limit/{point}/taps~0-{taps - 1}.nc"
    # the reference: one uninterrupted local run, meanwhile
    reference = subprocess.Popen([sys.executable, "-m", "analysis.cli", "simulate", SCENE,
                                  *(a for s in sw.sets[point] for a in ("--set", s)), "--seed", str(sw.seeds[point]),
                                  "--taps", str(taps), "--out", str(tmp_path / "reference.nc")],
                                 cwd=work, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    with slurm_cluster(tmp_path / "slurm") as env:
        first = _run(work, env, *SLURM_OPTIONS, "--set-resources", f"simulate_mc:runtime={LIMIT_MINUTES}",
                     "--latency-wait", "5", "--retries", "0", target, ok=False)   # one-value options last
        jobs = _jobs((tmp_path / "slurm" / "log" / "jobcomp.txt").read_text())
        assert list(_segment_jobs(first).values()) == [(0, taps - 1)], first.stdout[-3000:] + first.stderr[-3000:]
        killed, = _segment_jobs(first)
        job = jobs[killed]
        assert _minutes(job["TimeLimit"]) == LIMIT_MINUTES
        assert job["JobState"] == "TIMEOUT", f"the segment finished within its limit: raise WORK_SECONDS ({job})"
        # SIGTERM at the limit (slurmctld checks limits every 30 s)
        slurmd = (tmp_path / "slurm" / "log" / "slurmd.log").read_text()
        when = re.search(rf"\*\*\* JOB {killed} ON \S+ CANCELLED AT (\S+) DUE TO TIME LIMIT", slurmd).group(1)
        time_to_kill, killed_used = _used_seconds(dict(job, EndTime=when)), _used_seconds(job)
        assert 60 * LIMIT_MINUTES <= time_to_kill <= 60 * LIMIT_MINUTES + 35
        log = (work / f"results/logs/simulate/limit/{point}/taps~0-{taps - 1}.log").read_text()
        assert "terminated by signal 15 (SIGTERM)" in log, log
        saved = int(re.search(r"the completed taps 0\.\.(\d+) are kept in \S+\.parts/", log).group(1))
        assert 0 < saved < taps - 1 and not segment.exists()
        taps_saved, wall_saved = [], []     # the measured wall time of each tap: a recomputed one would differ
        for part in sorted(Path(f"{segment}.parts").glob("taps~*.nc"), key=_first_tap):
            with xr.open_dataset(part) as ds:
                taps_saved += list(ds["tap"].values)
                wall_saved.append(ds["wall_time"].values)
        assert taps_saved == list(range(saved + 1))
        wall_saved = np.concatenate(wall_saved)
        # saved before SIGKILL (the job itself ends at SIGKILL: its Snakemake waits for it)
        saved_at = max(p.stat().st_mtime for p in Path(f"{segment}.parts").glob("taps~*.nc"))
        time_to_save = saved_at - datetime.fromisoformat(when).timestamp()
        assert -1 <= time_to_save < KILL_WAIT
        # the rerun, with the time request of the cost model
        second = _run(work, env, *SLURM_OPTIONS, "--latency-wait", "5", target)
        jobs = _jobs((tmp_path / "slurm" / "log" / "jobcomp.txt").read_text())
        rerun = _segment_jobs(second)
    assert reference.wait(timeout=1800) == 0, reference.stdout.read()
    reference_wall = float(re.search(r"wall=([\d.]+)s", reference.stdout.read()).group(1))
    assert sorted(rerun.values()) == [(0, taps - 1), (taps, taps)]
    with xr.open_dataset(segment) as ds:          # the saved taps continued, not run again
        assert ds["wall_time"].values[:saved + 1].tobytes() == wall_saved.tobytes()
    assert_same_realization(tmp_path / "reference.nc", work / target)
    # the time request: twice the estimate plus 10 minutes, and the jobs used less
    report = [f"SIGTERM after {time_to_kill:.0f} s, saved {time_to_save:.0f} s later (job over after "
              f"{killed_used:.0f} s): taps 0..{saved} "
              f"of 0..{taps - 1} saved "
              f"(sized by {seconds_per_tap * 1e3:.1f} ms per tap); uninterrupted: {reference_wall:.0f} s of taps "
              f"against an estimate of {segment_seconds(scene, 0, taps):.0f} s"]
    for j, (a, b) in sorted(rerun.items()):
        job, est = jobs[j], segment_seconds(scene, a, b)
        limit, used = _minutes(job["TimeLimit"]), _used_seconds(job)
        assert job["JobState"] == "COMPLETED"
        assert limit == slurm_runtime_minutes(scene, a, b) == math.ceil(2 * est / 60 + 10)
        assert used <= 60 * limit
        report.append(f"taps {a}..{b}: estimate {est:.1f} s, asked {limit} min, used {used:.0f} s")
    print("\n".join(report))


def test_each_segment_job_asks_for_twice_its_estimate_plus_10_minutes(tmp_path, monkeypatch):
    """The rule as the workflow applies it (a dry run's resources), on a bed whose segments of
    one hour (by the estimate) are long enough to tell the factor 2 from the 10 minutes."""
    copy_scenes(tmp_path)
    hours = 1.0
    sweep = {"scene": SCENE, "set": {"n_particles": 20000, "box": {"lx": 40.0, "lz": 40.0}},
             "sweep": {"tap.gamma": [0.25]}, "seeds": 1, "taps": 1000, "segment": {"hours": hours},
             "analyses": ["nu_vs_tap"]}
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump({"sweeps": {"long": sweep}}))
    from analysis.config.sweep import load_sweeps
    from analysis.run.cost import seconds_per_tap, segment_seconds, slurm_runtime_minutes
    monkeypatch.chdir(tmp_path)
    sw = load_sweeps(yaml.safe_load((tmp_path / "sweep.yaml").read_text()), seconds_per_tap)["long"]
    (point, scene), = sw.scenes.items()
    target = f"results/realizations/long/{point}.nc"
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(tmp_path),
                           "--configfile", str(tmp_path / "sweep.yaml"), "-n", "--cores", "1", target],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    asked = {(int(a), int(b)): int(m) for a, b, m in re.findall(
        r"output: \S+/taps~(\d+)-(\d+)\.nc\n(?:.*\n)*?\s+resources: .*?runtime=(\d+)", proc.stdout)}
    assert sorted(asked) == sw.segments[point] and len(asked) > 2
    for (a, b), minutes in asked.items():
        estimate = segment_seconds(scene, a, b)
        assert minutes == slurm_runtime_minutes(scene, a, b) == math.ceil(2 * estimate / 60 + 10)
        assert 2 * estimate / 60 + 10 <= minutes <= 2 * 60 * hours + 11    # an H-hour segment: at most 2H + 10 min
