"""Run one realization: prepare, tap, observe, record, write.

The runner talks to a model only through the simulation interface
(`simcore.Simulation`: prepare, tap, positions_in_d, floor_height_in_d,
checkpoint, restore, diagnostics; `simcore.RecordsTimeSeries` when a model
records nu against time).  Tap k draws from `stage_rng(seed, k)`, so a realization resumed
from its file continues exactly as an uninterrupted run would.

While running, the state is saved every `checkpoint_seconds` to
`<out>.partial.nc` (status "partial"); the final file is written only when all
taps are done, and the partial file is then removed.  If a tap fails, the taps
before it stay in the partial file and the error propagates.
"""
import sys
import time
from pathlib import Path

from simcore import RecordsTimeSeries, Simulation
from simcore.observables import observe
from simcore.rng import stage_rng

from analysis.store import realization
from analysis.store.files import copy_atomic, write_atomic
from analysis.config.build import build_simulation, observation_params
from analysis.config.scene import SceneError


def partial_path(out):
    out = Path(out)
    return out.with_name(out.name + ".partial.nc")


def _comparable(scene):
    return {k: v for k, v in scene.items() if k not in ("taps", "seed")}


class Realization:
    def __init__(self, scene, seed, taps, out):
        self.scene, self.seed, self.taps, self.out = scene, int(seed), int(taps), Path(out)
        self.sim: Simulation = build_simulation(scene)
        self.obs = observation_params(scene)
        self.records, self.snapshots = [], {}
        self.wanted_snapshots = set(scene["observe"]["snapshots"])

    def _record(self, k, diag, wall):
        pos = self.sim.positions_in_d()
        rec = observe(pos, self.obs, self.sim.floor_height_in_d())
        rec.update(diag)
        rec["wall_time"] = wall
        series = self.sim.time_series() if isinstance(self.sim, RecordsTimeSeries) else None
        if series is not None:
            rec["series_time"], rec["series_nu"] = series["t"], series["nu"]
        self.records.append(rec)
        if k in self.wanted_snapshots:
            self.snapshots[k] = pos.copy()

    def resume_from(self, path):
        problem = incompatibility(path, self.scene, self.seed, self.taps)
        if problem:
            raise SceneError(f"--resume: {path} {problem}")
        _, _, records, snapshots, checkpoint = realization.read_for_resume(path)
        self.records, self.snapshots = records, snapshots
        self.sim.restore(checkpoint)

    def dataset(self, state=None):
        """The dataset of the taps recorded so far; `state` = (positions, checkpoint)
        taken before a tap that failed, else the simulation's current state."""
        positions, checkpoint = state or (self.sim.positions_in_d(), self.sim.checkpoint())
        cost = {"wall_time_total": float(sum(r["wall_time"] for r in self.records))}
        for name in ("mc_steps", "dem_steps"):
            if name in self.sim.diagnostics:
                cost[name.replace("_steps", "_steps_total")] = int(sum(r[name] for r in self.records))
        return realization.build_dataset(
            self.scene, self.seed, self.records, self.obs.bin_centres, positions,
            self.snapshots, checkpoint, self.sim.diagnostics, self.taps, cost)

    def run(self, progress=None, checkpoint_seconds=300.0):
        part = partial_path(self.out)
        if not self.records:
            t0 = time.perf_counter()
            diag = self.sim.prepare(stage_rng(self.seed, 0))
            self._record(0, diag, time.perf_counter() - t0)
        last_save = time.perf_counter()
        start = len(self.records)
        bar = progress(total=self.taps, initial=start - 1) if progress else None
        for k in range(start, self.taps + 1):
            before = (self.sim.positions_in_d().copy(), self.sim.checkpoint())
            t0 = time.perf_counter()
            try:
                diag = self.sim.tap(k, stage_rng(self.seed, k))
            except Exception:
                # keep every completed tap: the state before the failing one goes to the partial file
                write_atomic(self.dataset(before), part)
                raise
            self._record(k, diag, time.perf_counter() - t0)
            if bar:
                bar.update(1)
                bar.set_postfix(nu=f"{self.records[-1]['nu']:.4f}")
            if time.perf_counter() - last_save > checkpoint_seconds and k < self.taps:
                write_atomic(self.dataset(), part)
                last_save = time.perf_counter()
        if bar:
            bar.close()
        write_atomic(self.dataset(), self.out)
        if part.exists():
            part.unlink()
        return self.records


def simulate(scene, seed, taps, out, resume=False, progress=None, checkpoint_seconds=300.0, checkpoint=None):
    """Run (or continue) one realization and write it to `out`.

    resume: continue from `out` or its partial file (a different scene is an error).
    checkpoint: a kept copy of this realization (the workflow's checkpoint store):
    continued from when it holds the same scene and seed and no more taps than
    asked for, else ignored; refreshed with the result."""
    r = Realization(scene, seed, taps, out)
    sources = [p for p in (Path(out), partial_path(out)) if resume and p.exists()]
    if checkpoint is not None and Path(checkpoint).exists():
        problem = incompatibility(checkpoint, scene, seed, taps)
        if problem:
            print(f"taprelax: starting afresh, not from {checkpoint}: it {problem}", file=sys.stderr)
        else:
            sources.append(Path(checkpoint))
    if sources:
        r.resume_from(max(sources, key=_taps_in))
    records = r.run(progress=progress, checkpoint_seconds=checkpoint_seconds)
    if checkpoint is not None:
        copy_atomic(out, checkpoint)
    return records


def incompatibility(path, scene, seed, taps):
    """Why the realization file at `path` cannot be continued to `taps` taps of (scene, seed), or None."""
    import xarray as xr
    import yaml
    with xr.open_dataset(path) as ds:
        old_scene, old_seed, done = yaml.safe_load(ds.attrs["scene"]), int(ds.attrs["seed"]), int(ds.attrs["taps_done"])
    if old_seed != int(seed):
        return f"was run with seed {old_seed}, not {seed}"
    if _comparable(old_scene) != _comparable(scene):
        diff = sorted(k for k in set(old_scene) | set(scene)
                      if k not in ("taps", "seed") and old_scene.get(k) != scene.get(k))
        return f"was run with a different scene (sections differing: {diff}); only the number of taps may change"
    if done > taps:
        return f"already holds {done} taps, more than the {taps} asked for"
    return None


def _taps_in(path):
    import xarray as xr
    with xr.open_dataset(path) as ds:
        return int(ds.attrs.get("taps_done", -1))


def progress_bar():
    """A tqdm factory when stderr is a terminal, else None."""
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    return lambda **kw: tqdm(unit="tap", desc="taps", **kw)
