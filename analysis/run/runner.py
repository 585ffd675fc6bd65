"""Run one realization: prepare, tap, observe, record, write.

The runner talks to a model only through the simulation interface
(`simcore.Simulation`: prepare, tap, positions_in_d, floor_height_in_d,
checkpoint, restore, diagnostics; `simcore.RecordsTimeSeries` when a model
records nu against time).  Tap k draws from `stage_rng(seed, k)`, so a realization resumed
from a saved state continues exactly as an uninterrupted run would.

Progress is saved as *parts* (analysis.store.realization): every
`checkpoint_seconds` the taps recorded since the last save go to a new file
`<out>.parts/taps~A-B.nc` with the state after tap B, so a save costs the same
whatever the number of taps done.  The records also stay in memory (a few
hundred bytes a tap), so when all taps are done `out` is written from them in
one go and the parts are removed; parts are read back only when a run resumes
from them.  A run that fails or is killed keeps its parts: `--resume`
continues from the last one.

An output may cover only taps first_tap..taps (a workflow segment): it then
starts from the state at the end of `start_from`, the part before it.
"""
import os
import sys
import tempfile
import time
from pathlib import Path

from simcore import RecordsTimeSeries, Simulation
from simcore.observables import observe
from simcore.rng import stage_rng

from analysis.store import realization
from analysis.store.realization import RealizationFormatError
from analysis.config.build import build_simulation, observation_params
from analysis.config.scene import SceneError


class RunFailed(RuntimeError):
    """A run that failed; `saved` says where its completed taps are."""


def parts_dir(out):
    out = Path(out)
    return out.with_name(out.name + ".parts")


def part_name(first, last):
    return f"taps~{first}-{last}.nc"


def _comparable(scene):
    return {k: v for k, v in scene.items() if k not in ("taps", "seed")}


class Realization:
    def __init__(self, scene, seed, taps, out, first_tap=0, bed=None):
        self.scene, self.seed, self.taps, self.out = scene, int(seed), int(taps), Path(out)
        self.first_tap = int(first_tap)
        try:
            self.sim: Simulation = build_simulation(scene, bed)
        except (ValueError, OverflowError) as exc:      # simcore's records refuse what they cannot run
            if isinstance(exc, SceneError):
                raise
            raise SceneError(str(exc)) from None
        self.obs = observation_params(scene)
        self.kept_profile = realization.profile_schedule(scene)
        self.wanted_snapshots = set(scene["observe"]["snapshots"])
        self.chain = []            # parts of earlier runs holding taps first_tap .. run_from - 1
        self.written = []          # parts this run saved (its records stay in memory too)
        self.state_before_failure = None   # (positions, checkpoint) before a tap that failed
        self.next_tap = self.first_tap
        self._fresh()

    def _fresh(self):
        """This run's records and snapshots start at the next tap; none of them saved yet."""
        self.records, self.snapshots, self.run_from, self.saved = [], {}, self.next_tap, 0

    def _record(self, k, diag, wall):
        pos = self.sim.positions_in_d()
        rec = observe(pos, self.obs, self.sim.floor_height_in_d())
        if not self.kept_profile(k):
            for name in realization.SCHEDULED:
                del rec[name]
        rec.update(diag)
        rec["wall_time"] = wall
        series = self.sim.time_series() if isinstance(self.sim, RecordsTimeSeries) else None
        if series is not None:
            rec["series_time"], rec["series_nu"] = series["t"], series["nu"]
        self.records.append(rec)
        if k in self.wanted_snapshots:
            self.snapshots[k] = pos.copy()
        self.next_tap = k + 1

    def continue_from(self, chain):
        """Take the saved parts `chain` of earlier runs (contiguous from first_tap) as done
        and restore the state at the end of the last one."""
        last = realization.open_realization(chain[-1])
        self.sim.restore(realization.state_of(last))
        self.chain = list(chain)
        self.next_tap = int(last.attrs["taps_done"]) + 1
        self._fresh()

    def catch_up(self, earlier):
        """Reach the state after tap first_tap - 1 when the part before this one is unreadable:
        from the state at the end of `earlier` (an older part of this realization) or, with
        None, from the start; the taps in between run again, bit for bit, unrecorded."""
        if earlier is not None:
            ds = realization.open_realization(earlier)
            self.sim.restore(realization.state_of(ds))
            k0 = int(ds.attrs["taps_done"]) + 1
        else:
            self.sim.prepare(stage_rng(self.seed, 0))
            k0 = 1
        for k in range(k0, self.first_tap):
            self.sim.tap(k, stage_rng(self.seed, k))
            if isinstance(self.sim, RecordsTimeSeries):
                self.sim.time_series()          # what a recorded tap would have taken out
        print(f"taprelax: ran taps {k0}..{self.first_tap - 1} again from "
              f"{earlier if earlier is not None else 'the start'}", file=sys.stderr)

    def restore_state(self, path):
        """Start from the state at the end of another part (the segment before this one)."""
        ds = realization.open_realization(path)
        problem = _mismatch(ds, self.scene, self.seed)
        if problem:
            raise SceneError(f"--start-from: {path} {problem}")
        if int(ds.attrs["taps_done"]) != self.first_tap - 1:
            raise SceneError(f"--start-from: {path} ends at tap {ds.attrs['taps_done']}, "
                             f"this part starts at tap {self.first_tap}")
        self.sim.restore(realization.state_of(ds))

    def dataset(self, state=None, reason=None, since=0):
        """The dataset of this run's taps from its record `since` on; `state` = (positions,
        checkpoint) taken before a tap that failed, else the simulation's current state."""
        positions, checkpoint = state or (self.sim.positions_in_d(), self.sim.checkpoint())
        first = self.run_from + since
        snapshots = {t: p for t, p in self.snapshots.items() if t >= first}
        return realization.build_dataset(
            self.scene, self.seed, self.records[since:], self.obs.bin_centres, positions,
            snapshots, checkpoint, self.sim.diagnostics, self.taps, first_tap=first, reason=reason)

    def save_part(self, state=None):
        """Write the taps since the last save, and the state, as a part: constant work per
        save whatever the taps done (the records stay in memory for the final write)."""
        if len(self.records) == self.saved:
            return
        path = parts_dir(self.out) / part_name(self.run_from + self.saved, self.next_tap - 1)
        realization.write_realization(self.dataset(state, since=self.saved), path)
        self.written.append(path)
        self.saved = len(self.records)

    def result(self, reason=None):
        """The whole output: the parts of earlier runs (read once) and this run's taps."""
        pieces = [realization.open_realization(p) for p in self.chain]
        if self.records or not pieces:
            pieces.append(self.dataset(state=self.state_before_failure, reason=reason))
        ds = realization.combine(pieces)
        if reason:
            ds.attrs.update(status="failed", reason=str(reason))
        return ds

    def run(self, progress=None, checkpoint_seconds=300.0):
        if self.next_tap == 0:
            t0 = time.perf_counter()
            diag = self.sim.prepare(stage_rng(self.seed, 0))
            self._record(0, diag, time.perf_counter() - t0)
        last_save = time.perf_counter()
        bar = progress(total=self.taps - self.first_tap, initial=self.next_tap - self.first_tap) if progress else None
        for k in range(self.next_tap, self.taps + 1):
            before = (self.sim.positions_in_d().copy(), self.sim.checkpoint())
            t0 = time.perf_counter()
            try:
                diag = self.sim.tap(k, stage_rng(self.seed, k))
            except Exception:
                # keep every completed tap: they and the state before the failing one become a part
                self.state_before_failure = before
                self.save_part(before)
                raise
            except BaseException as exc:
                # interrupted (Ctrl-C, a scheduler's SIGTERM at its time limit): the taps done since
                # the last progress save are kept the same way, for --resume
                self.save_part(before)
                if self.written:
                    exc.add_note(f"the completed taps {self.first_tap}..{k - 1} are kept in "
                                 f"{parts_dir(self.out)}/ (continue with --resume)")
                raise
            self._record(k, diag, time.perf_counter() - t0)
            if bar:
                bar.update(1)
                bar.set_postfix(nu=f"{self.records[-1]['nu']:.4f}")
            if time.perf_counter() - last_save > checkpoint_seconds and k < self.taps:
                self.save_part()
                last_save = time.perf_counter()
        if bar:
            bar.close()


def _mismatch(ds, scene, seed):
    """Why the part `ds` is not of the realization (scene, seed), or None."""
    import yaml
    try:
        old_scene = yaml.safe_load(ds.attrs["scene"])
    except yaml.YAMLError:
        return "is not a taprelax realization (its scene attribute is not YAML)"
    if not isinstance(old_scene, dict):
        return "is not a taprelax realization (its scene attribute is not a mapping)"
    old_seed = int(ds.attrs["seed"])
    if old_seed != int(seed):
        return f"was run with seed {old_seed}, not {seed}"
    if _comparable(old_scene) != _comparable(scene):
        diff = sorted(k for k in set(old_scene) | set(scene)
                      if k not in ("taps", "seed") and old_scene.get(k) != scene.get(k))
        return f"was run with a different scene (sections differing: {diff}); only the number of taps may change"
    return None


def incompatibility(path, scene, seed, taps):
    """Why the realization file at `path` cannot be continued to `taps` taps of (scene, seed), or None."""
    return _examine(path, scene, seed, taps)[0]


def _examine(path, scene, seed, taps):
    """(incompatibility, or None; the (first tap, last tap) the file holds, None if unreadable),
    from one reading of the file."""
    try:
        ds = realization.open_realization(path)
    except RealizationFormatError as exc:
        return str(exc).removeprefix(f"{path} "), None
    done = int(ds.attrs["taps_done"])
    span = (int(ds.attrs.get("first_tap", 0)), done)
    problem = _mismatch(ds, scene, seed)
    if problem:
        return problem, span
    if ds.attrs.get("status") == "failed":
        return f"holds a failed run ({ds.attrs.get('reason', 'no reason recorded')})", span
    if done > taps:
        return f"already holds {done} taps, more than the {taps} asked for", span
    return None, span


def find_chain(candidates, scene, seed, first_tap, taps):
    """The longest run of candidate parts that is contiguous from first_tap, ends at or
    before `taps` and belongs to (scene, seed); unusable candidates are reported."""
    spans = {}
    for path in candidates:
        problem, span = _examine(path, scene, seed, taps)
        if problem:
            print(f"taprelax: not continuing from {path}: it {problem}", file=sys.stderr)
            continue
        spans[Path(path)] = span
    chain, at = [], first_tap
    while True:
        nxt = [p for p, (a, b) in spans.items() if a == at]
        if not nxt:
            return chain
        best = max(nxt, key=lambda p: spans[p][1])
        chain.append(best)
        at = spans[best][1] + 1


def older_segments(out, first_tap, taps):
    """Files `taps~FIRST-N.nc` beside `out` with N < taps: the same segment of a
    realization run before `taps` was raised (the workflow's segment names)."""
    out, older = Path(out), []
    for f in out.parent.glob(f"taps~{first_tap}-*.nc"):
        last = f.name[len(f"taps~{first_tap}-"):-len(".nc")]
        if last.isdigit() and int(last) < taps and f != out:
            older.append(f)
    return sorted(older)


def earlier_part(path, scene, seed, first_tap, taps):
    """The readable part of (scene, seed) beside `path` that ends latest before tap
    first_tap - 1 (the workflow's segment names), or None."""
    best, best_end = None, -1
    for f in Path(path).parent.glob("taps~*-*.nc"):
        span = f.name[len("taps~"):-len(".nc")].split("-")
        if len(span) != 2 or not all(x.isdigit() for x in span) or f == Path(path):
            continue
        end = int(span[1])
        if best_end < end < first_tap - 1 and incompatibility(f, scene, seed, taps) is None:
            best, best_end = f, end
    return best


def simulate(scene, seed, taps, out, resume=False, progress=None, checkpoint_seconds=300.0,
             first_tap=0, start_from=None, supersede=(), record_failure=False, supersede_older=False, bed=None):
    """Run (or continue) one realization's taps first_tap..taps and write them to `out`.

    resume: continue from `out` and from the parts of an unfinished run in `out`.parts/
    (a different scene is an error).  start_from: the part ending at tap first_tap - 1
    whose final state this output continues (a workflow segment).  supersede: older
    files of this output (same first tap, fewer taps): continued from when they
    match, removed once `out` is written; supersede_older: also the older segment files
    beside `out` (`older_segments`).  record_failure: a failed run writes `out`
    with status "failed" and its reason (and the completed taps) instead of raising.
    bed: the positions of the scene's bed file (analysis.config.build.bed_provenance), so
    that it is not read again.  Returns the written dataset."""
    out = Path(out)
    r = Realization(scene, seed, taps, out, first_tap, bed)
    pdir = parts_dir(out)
    saved = sorted(pdir.glob("taps~*.nc")) if pdir.is_dir() else []
    if saved and not resume:
        raise SceneError(f"{pdir} holds the saved taps of an unfinished run: add --resume to continue it, "
                         "or remove that folder to start afresh")
    if resume and out.exists():
        problem = incompatibility(out, scene, seed, taps)
        if problem:
            raise SceneError(f"--resume: {out} {problem}")
    if supersede_older:           # older segment files beside `out`: same first tap, fewer taps
        supersede = list(supersede) + older_segments(out, first_tap, taps)
    superseded = []               # only files of this realization are continued from and removed, never others
    for p in map(Path, supersede):
        problem = incompatibility(p, scene, seed, taps) if p.is_file() else None
        if problem:
            print(f"taprelax: not continuing from (nor removing) {p}: it {problem}", file=sys.stderr)
        elif p.is_file():
            superseded.append(p)
    candidates = ([out] if resume and out.exists() else []) + superseded + saved
    upstream, earlier = None, None
    if start_from is not None:
        try:
            upstream = realization.open_realization(start_from)
        except RealizationFormatError as exc:
            # a truncated or garbage part before this one: set it aside (the workflow rebuilds
            # it) and start from the last good earlier part of this realization, or afresh
            from analysis.store.files import set_aside
            set_aside(start_from, f"cannot be read ({str(exc).removeprefix(str(start_from) + ' ')})")
            earlier = earlier_part(start_from, scene, seed, first_tap, taps)
    if upstream is not None:
        if upstream.attrs.get("status") == "failed":
            if not record_failure:
                raise RunFailed(f"{start_from} holds a failed run: {upstream.attrs.get('reason')}")
            # nothing to run: record the upstream failure (a combine stops at the first failed part)
            reason = f"the segment before failed ({start_from}): {upstream.attrs.get('reason')}"
            print(f"taprelax: not run: {reason}", file=sys.stderr)
            ds = upstream.assign_attrs(reason=reason)
            realization.write_realization(ds, out)
            return ds
    chain = find_chain(candidates, scene, seed, first_tap, taps)
    if chain:
        r.continue_from(chain)
    elif upstream is not None:
        r.restore_state(start_from)
    try:
        if start_from is not None and upstream is None and not chain:
            r.catch_up(earlier)
        r.run(progress=progress, checkpoint_seconds=checkpoint_seconds)
    except Exception as exc:
        reason = f"{type(exc).__name__}: {exc}"
        if not record_failure:
            where = f"; the completed taps are kept in {pdir}/ (continue with --resume)" if r.written else ""
            raise RunFailed(f"{reason}{where}") from exc
        return _write_failed(r, out, reason)
    ds = r.result()
    _write_or_keep(ds, out, r)
    _remove(r.chain + r.written, keep=out)
    _remove(superseded, keep=out)
    if pdir.is_dir() and not any(pdir.iterdir()):
        pdir.rmdir()
    return ds


def _write_or_keep(ds, out, r):
    """Write the finished result to `out`; if that fails, keep it where it can be written
    (as the last part in out.parts/, which --resume picks up, else the temporary folder)
    and say where: a finished simulation is never lost."""
    try:
        realization.write_realization(ds, out)
        return
    except Exception as exc:
        problem = f"{type(exc).__name__}: {exc}"
    first, last = int(ds.attrs["first_tap"]), int(ds.attrs["taps_done"])
    places = [(parts_dir(out) / part_name(first, last), " (run the same command with --resume to write it)"),
              (Path(tempfile.gettempdir()) / f"taprelax-kept-{os.getpid()}-{out.name}", "")]
    for place, how in places:
        try:
            realization.write_realization(ds, place)
        except Exception:
            continue
        r.chain = [p for p in r.chain if Path(p) != place]   # not to be removed
        raise RunFailed(f"could not write {out} ({problem}); the finished result (taps {first}..{last}) "
                        f"is kept in {place}{how}")
    raise RunFailed(f"could not write {out} ({problem}), nor keep the result anywhere else")


def check_output(out, scene, seed, taps, resume=False, scene_path=None):
    """Refuse, before any work, an output that would destroy something or could not be
    written: an empty name, the scene file itself, a directory or device, an existing
    file that is not a realization of this scene (unless --resume continues it), a folder
    that cannot be written, or attributes netCDF cannot store."""
    if not str(out).strip():
        raise SceneError("--out: empty file name")
    out = Path(out)
    if str(out).endswith(("/", os.sep)) or out.name in ("", ".", ".."):
        raise SceneError(f"--out {out}: names a directory, not a file")
    if scene_path is not None and out.exists() and Path(scene_path).exists() and os.path.samefile(out, scene_path):
        raise SceneError(f"--out {out}: is the scene file itself; choose another output")
    if out.exists():
        if out.is_dir():
            raise SceneError(f"--out {out}: is a directory, not a file")
        if not out.is_file():
            raise SceneError(f"--out {out}: exists and is not a regular file (a device, pipe or socket); "
                             "refusing to replace it")
        if not resume:
            problem = _not_of_scene(out, scene, seed, taps)
            if problem:
                raise SceneError(f"--out {out}: exists and {problem}; refusing to overwrite it "
                                 "(move it away or choose another --out)")
    parent = out.parent
    if parent.exists() and not parent.is_dir():
        raise SceneError(f"--out {out}: {parent} is not a directory")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SceneError(f"--out {out}: cannot create the folder {parent} ({exc.strerror or exc})") from None
    _probe_write(out, scene, seed, taps)


def _not_of_scene(out, scene, seed, taps):
    """Why a run of `scene` (seed, up to tap `taps`) may not overwrite the existing file `out`,
    or None: it is not a realization of that scene, it is another seed's, or it holds more
    taps than the run will write (a rerun with fewer taps would throw them away)."""
    try:
        ds = realization.open_realization(out)
    except RealizationFormatError as exc:
        return str(exc).removeprefix(f"{out} ")
    except OSError as exc:
        return f"cannot be read ({exc})"
    problem = _mismatch(ds, scene, seed)       # not a realization, another seed's or another scene's
    if problem:
        return problem
    if int(ds.attrs["taps_done"]) > taps:
        return f"holds taps up to {int(ds.attrs['taps_done'])}, more than this run's {taps}"
    return None


def _probe_write(out, scene, seed, taps):
    """Write an empty dataset with every attribute the result will carry beside `out`:
    the folder must be writable and netCDF must hold each attribute (a seed beyond
    int64, a value of an odd type) before hours of simulation, not after."""
    import numpy as np
    n_bins = 1
    ds = realization.build_dataset(scene, seed, [], np.zeros(n_bins), np.zeros((0, 3)), {}, {}, {}, taps)
    probe = out.with_name(f".{out.name}.{os.getpid()}.probe.nc")
    try:
        realization.write_realization(ds, probe)
    except OSError as exc:
        raise SceneError(f"--out {out}: cannot write in {out.parent or '.'} ({exc.strerror or exc})") from None
    except Exception as exc:
        raise SceneError(f"--out {out}: the scene's attributes cannot be stored in netCDF "
                         f"({type(exc).__name__}: {exc})") from None
    finally:
        if probe.exists():
            probe.unlink()


def _write_failed(r, out, reason):
    """`out` as a failed run: the taps that completed, the reason; the parts stay for a retry."""
    print(f"taprelax: run failed: {reason}", file=sys.stderr)
    ds = r.result(reason=reason) if (r.chain or r.records) else r.dataset(reason=reason)
    realization.write_realization(ds, out)
    return ds


def _remove(paths, keep):
    for p in paths:
        p = Path(p)
        if p.exists() and p.resolve() != Path(keep).resolve():
            p.unlink()


def combine_files(paths, out):
    """Combine contiguous parts (files, in tap order) into the realization file `out`;
    parts after a failed one (which could not run) are left out.  Returns the dataset."""
    parts = []
    for p in paths:
        parts.append(realization.open_realization(p))
        if parts[-1].attrs.get("status") == "failed":
            break
    ds = realization.combine(parts)
    if Path(out).is_file():
        import yaml
        problem = _not_of_scene(out, yaml.safe_load(ds.attrs["scene"]), int(ds.attrs["seed"]),
                                int(ds.attrs["taps_done"]))
        if problem:
            raise SceneError(f"--out {out}: exists and {problem}; refusing to overwrite it "
                             "(move it away or choose another --out)")
    realization.write_realization(ds, out)
    return ds


def progress_bar():
    """A tqdm factory when stderr is a terminal, else None."""
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    return lambda **kw: tqdm(unit="tap", desc="taps", **kw)
