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
from analysis.store.parts import read_records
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


def part_span(path):
    """The taps a file holds by its name `taps~FIRST-LAST.nc` (`part_name`), or None.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    tuple of int or None
        (first tap, last tap)."""
    span = Path(path).name.removeprefix("taps~").removesuffix(".nc").split("-")
    if not Path(path).name.startswith("taps~") or len(span) != 2 or not all(x.isdigit() for x in span):
        return None
    return int(span[0]), int(span[1])


def find_chain(candidates, scene, seed, first_tap, taps, by_name=()):
    """The longest run of candidate parts that is contiguous from `first_tap`, ends at or
    before `taps` and belongs to (scene, seed); unusable candidates are reported on stderr.

    A candidate in `by_name` (a run's saved parts) is taken for the taps its name states
    (`part_span`) without being opened: only the chain's last file, whose state is
    continued, is read and checked here, whatever the number of parts; the others are
    checked when they are combined (`analysis.store.parts.read_records`).

    Parameters
    ----------
    candidates : iterable of Path
    scene : Scene
    seed : int
    first_tap, taps : int
        The taps the run writes.
    by_name : iterable of Path
        The candidates whose names may be trusted until they are combined.

    Returns
    -------
    list of Path
        In tap order; empty when none starts at `first_tap`."""
    named = {Path(p) for p in by_name}
    spans, unchecked = {}, set()
    for path in map(Path, candidates):
        span = part_span(path) if path in named else None
        if span is not None:
            if span[1] > taps:
                print(f"taprelax: not continuing from {path}: it already holds {span[1]} taps, "
                      f"more than the {taps} asked for", file=sys.stderr)
            else:
                spans[path] = span
                unchecked.add(path)
            continue
        problem, span = _examine(path, scene, seed, taps)
        if problem:
            print(f"taprelax: not continuing from {path}: it {problem}", file=sys.stderr)
            continue
        spans[path] = span
    while True:
        chain = _longest(spans, first_tap)
        if not chain or chain[-1] not in unchecked:
            return chain
        problem, span = _examine(chain[-1], scene, seed, taps)
        unchecked.discard(chain[-1])
        if problem or span != spans[chain[-1]]:
            print(f"taprelax: not continuing from {chain[-1]}: it "
                  f"{problem or f'holds taps {span[0]}..{span[1]}, not those its name states'}", file=sys.stderr)
            del spans[chain[-1]]


def _longest(spans, first_tap):
    """The chain through {path: (first, last)} from `first_tap`, taking the longest part at each step."""
    starting = {}
    for p, (a, b) in spans.items():
        starting.setdefault(a, []).append(p)
    chain, at = [], first_tap
    while at in starting:
        best = max(starting[at], key=lambda p: spans[p][1])
        chain.append(best)
        at = spans[best][1] + 1
    return chain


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


def set_damaged_aside(r, exc):
    """A part of the chain of `r` found damaged when it is combined (`Realization.result`): the
    taps of this run are saved as a part, and the damaged file is set aside (never deleted).

    Parameters
    ----------
    r : Realization
    exc : RealizationFormatError or FileNotFoundError
        What `Realization.result` raised, with the file as its `path`.

    Returns
    -------
    bool
        Whether every tap of this run is saved (`Realization.kept` says where)."""
    from analysis.store.files import set_aside
    r.save_completed()
    if isinstance(exc, RealizationFormatError):
        set_aside(exc.path, str(exc).removeprefix(f"{exc.path} "))
    else:
        print(f"taprelax: warning: {exc.path} has gone", file=sys.stderr)
    return not r.unsaved_because


def left_behind(saved, ds):
    """The saved parts, not continued from, that the written output `ds` makes redundant: those
    of its realization holding only taps it holds (after a part before them was set aside, a
    rerun ran their taps again).  Only they are read; any other file is left as it is.

    Parameters
    ----------
    saved : list of Path
        The parts in the output's parts folder when the run began.
    ds : xarray.Dataset
        The output as written.

    Returns
    -------
    list of Path"""
    first, last = reading.first_tap(ds), reading.taps_done(ds)
    redundant = []
    for p in saved:
        span = part_span(p)
        if not p.is_file() or span is None or not first <= span[0] <= span[1] <= last:
            continue
        try:
            part = read_records(p)
        except (RealizationFormatError, OSError):
            continue
        if ((part.first_tap, part.taps_done) == span and int(part.attrs["seed"]) == int(ds.attrs["seed"])
                and realization.without_taps(str(part.attrs["scene"])) == realization.without_taps(ds.attrs["scene"])):
            redundant.append(p)
    return redundant
