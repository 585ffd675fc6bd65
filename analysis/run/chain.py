"""Finding the earlier parts and segments of a realization.

A run saves its progress as *parts* `<out>.parts/taps~A-B.nc` (`parts_dir`,
`part_name`); a workflow segment is a file `taps~FIRST-LAST.nc` beside the others
of its realization.  A part may be continued only by a run of the same
realization: the same seed and the same scene, parameter by parameter (the
file's recorded scene typed through the same `Scene.from_mapping` as the run's),
the number of taps aside.
"""
import sys
from pathlib import Path

import yaml

from analysis.config.scene import Scene, SceneError
from analysis.store import reading, realization
from analysis.store.realization import RealizationFormatError


def parts_dir(out):
    """The folder of the saved progress of the output `out`.

    Parameters
    ----------
    out : str or Path
        A realization file.

    Returns
    -------
    Path
        `out` with `.parts` appended to its name."""
    out = Path(out)
    return out.with_name(out.name + ".parts")


def part_name(first, last):
    """The file name of a part (or segment).

    Parameters
    ----------
    first, last : int
        The first and the last tap it holds.

    Returns
    -------
    str
        `taps~FIRST-LAST.nc`."""
    return f"taps~{first}-{last}.nc"


def mismatch(ds, scene, seed):
    """Why the part `ds` is not of the realization (scene, seed), or None.

    Parameters
    ----------
    ds : xarray.Dataset
        A realization file or part, as opened by analysis.store.realization.
    scene : Scene
    seed : int

    Returns
    -------
    str or None
        The reason, worded to follow the file's name."""
    try:
        old_scene = reading.recorded_scene(ds)
    except yaml.YAMLError:
        return "is not a taprelax realization (its scene attribute is not YAML)"
    if not isinstance(old_scene, dict):
        return "is not a taprelax realization (its scene attribute is not a mapping)"
    old_seed = reading.recorded_seed(ds)
    if old_seed != int(seed):
        return f"was run with seed {old_seed}, not {seed}"
    try:
        old = Scene.from_mapping(old_scene)
    except SceneError as exc:
        return f"was run with a different scene (its scene is not one of this taprelax: {exc})"
    diff = old.sections_differing(scene)
    if diff:
        return f"was run with a different scene (sections differing: {diff}); only the number of taps may change"
    return None


def incompatibility(path, scene, seed, taps):
    """Why the realization file at `path` cannot be continued to `taps` taps of (scene, seed).

    Parameters
    ----------
    path : str or Path
    scene : Scene
    seed : int
    taps : int
        The last tap the run will write.

    Returns
    -------
    str or None
        The reason, or None when the file can be continued."""
    return _examine(path, scene, seed, taps)[0]


def _examine(path, scene, seed, taps):
    """(incompatibility, or None; the (first tap, last tap) the file holds, None if unreadable),
    from one reading of the file."""
    try:
        ds = realization.open_realization(path)
    except RealizationFormatError as exc:
        return str(exc).removeprefix(f"{path} "), None
    done = reading.taps_done(ds)
    span = (reading.first_tap(ds), done)
    problem = mismatch(ds, scene, seed)
    if problem:
        return problem, span
    if ds.attrs.get("status") == "failed":
        return f"holds a failed run ({ds.attrs.get('reason', 'no reason recorded')})", span
    if done > taps:
        return f"already holds {done} taps, more than the {taps} asked for", span
    return None, span


def find_chain(candidates, scene, seed, first_tap, taps):
    """The longest run of candidate parts that is contiguous from `first_tap`, ends at or
    before `taps` and belongs to (scene, seed); unusable candidates are reported on stderr.

    Parameters
    ----------
    candidates : iterable of Path
    scene : Scene
    seed : int
    first_tap, taps : int
        The taps the run writes.

    Returns
    -------
    list of Path
        In tap order; empty when none starts at `first_tap`."""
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
    """The files `taps~FIRST-N.nc` beside `out` with N < taps: the same segment of a
    realization run before `taps` was raised (the workflow's segment names).

    Parameters
    ----------
    out : str or Path
    first_tap, taps : int

    Returns
    -------
    list of Path
        Sorted by name."""
    out, older = Path(out), []
    for f in out.parent.glob(f"taps~{first_tap}-*.nc"):
        last = f.name[len(f"taps~{first_tap}-"):-len(".nc")]
        if last.isdigit() and int(last) < taps and f != out:
            older.append(f)
    return sorted(older)


def earlier_part(path, scene, seed, first_tap, taps):
    """The readable part of (scene, seed) beside `path` that ends latest before tap
    first_tap - 1 (the workflow's segment names).

    Parameters
    ----------
    path : str or Path
        The part before the segment, which could not be read.
    scene : Scene
    seed : int
    first_tap, taps : int

    Returns
    -------
    Path or None"""
    best, best_end = None, -1
    for f in Path(path).parent.glob("taps~*-*.nc"):
        span = f.name[len("taps~"):-len(".nc")].split("-")
        if len(span) != 2 or not all(x.isdigit() for x in span) or f == Path(path):
            continue
        end = int(span[1])
        if best_end < end < first_tap - 1 and incompatibility(f, scene, seed, taps) is None:
            best, best_end = f, end
    return best
