"""The realization file: one realization as a self-describing netCDF4 dataset.

Dimensions: `tap` (0 = the initial state), `profile_tap` (the taps whose
profiles and contact distributions were kept, on the schedule the scene's
`observe.profiles` states), `y` (profile bin centres, in d), `n_contacts`,
`particle`, `xyz`, and `snapshot` (taps whose positions were asked for).
Per-tap scalars are stored at every tap; profiles only on the schedule, as
float32 (7 significant digits, far below their statistical error of about
1e-2 per bin); everything is chunked and compressed (zlib, shuffle).  The file
is a CF-1.8 file (analysis.store.cf): every scene parameter is an attribute
named by its dotted key with the dots doubled into underscores (`tap.gamma` ->
`tap__gamma`; `cf.get(ds.attrs, "tap.gamma")` reads it), the full resolved
scene is the attribute `scene` (YAML), lengths in sphere diameters have units
"1" and `nondimensional_unit: "d"`, integers are int32, and the code and
library versions are recorded.

A *part* is the same format over a contiguous range of taps
(`first_tap`..`taps_done`) that ends with the model state after its last tap:
a run saves its progress as parts (constant work per save, whatever the taps
done), a chained workflow segment is a part, and `combine` concatenates parts
into the realization file, bit for bit equal to one uninterrupted run.  The
state lives in variables named `checkpoint__<name>` (for MC the positions, for
DEM also velocities and contact history), so a file or part can be continued.
Files are written atomically (analysis.store.files), so a killed job never
leaves a file that looks complete; `status` is "complete" only when all
requested taps are in ("partial" before, "failed" with a `reason` after a
failed run).  Files of an older format are refused with a message that says
how to regenerate them.  This module writes the format; other modules read it
through analysis.store.reading.
"""
import hashlib
import re
from pathlib import Path

import numpy as np
import xarray as xr
import yaml

from analysis.store import cf
from analysis.store.files import write_atomic
from analysis.store.provenance import code_version, library_versions
from simcore.observables import MAX_CONTACTS

CHECKPOINT_PREFIX = "checkpoint__"
FORMAT_VERSION = 3
COMPRESSION = {"zlib": True, "complevel": 4, "shuffle": True}
TAP_CHUNK = 4096            # taps per chunk of a per-tap variable
CHECKSUM_ATTR = "data_sha256"   # the SHA-256 of the file's numeric data (`data_checksum`)
WARNING_ATTR = "warning"        # what a complete-looking file did not reach (`settle_warning`)
CHANGED = "has been changed: its data do not match its recorded checksum (data_sha256): edited or damaged"

OBSERVABLES = {
    # name: (units, long_name)
    "nu": ("1", "bulk solids fraction over [y_lo, h - margin] (exact cap volumes)"),
    "nu_global": ("1", "global solids fraction N (pi d^3/6) / (Lx Lz h)"),
    "height": ("d", "free-surface height h above the floor"),
    "potential_energy": ("m g d", "potential energy per particle (mean centre height above the floor)"),
    "coordination": ("1", "mean sphere-sphere contacts of bulk spheres (cut-off contact_cutoff d)"),
    "floor_contacts": ("1", "spheres touching the floor (same cut-off)"),
    "n_bar_outside": ("1", "fraction of centres outside the profile range"),
    "wall_time": ("s", "wall-clock time spent on this tap (tap 0: preparing the initial state)"),
}
PROFILES = {
    "nu_profile": ("1", "solids fraction in the bin (exact slab volumes)"),
    "n_bar": ("1", "fraction of all sphere centres in the bin"),
}
DISTRIBUTIONS = {"coordination_distribution": ("1", "distribution of sphere-sphere contacts of bulk spheres")}
SCHEDULED = tuple(PROFILES) + tuple(DISTRIBUTIONS)   # kept at the profile taps only, as float32
# The tap intensity in every convention (docs/MODELS.md, "Tap intensity"): a short name ->
# the per-tap variable(s) holding it (DEM: simcore.dem.DEMSimulation.diagnostics; MC:
# simcore.mc.MCSimulation.diagnostics); the first one a file has is used.  The catalog's
# columns and the analyses' `abscissa` option go by these names.
INTENSITY_VARIABLES = {
    "Gamma": ("drive_Gamma",), "amplitude_over_d": ("drive_amplitude_over_d",), "amplitude": ("drive_amplitude",),
    "omega": ("drive_omega",), "frequency": ("drive_frequency",), "duration": ("drive_duration",),
    "height_before": ("drive_height_before",), "epsilon": ("drive_epsilon",),
    "lift_energy": ("mc_lift_energy", "dem_lift_energy"),
}


class RealizationFormatError(ValueError):
    """A file that is not a realization of this format; the message says how to regenerate it."""


def flat_scene(d, prefix=""):
    """The parameters of a nested scene by their dotted keys, in the scene's order.

    The dotted keys name the file's attributes (analysis.store.cf) and the catalog's
    parameters.

    Parameters
    ----------
    d : mapping
        A nested scene ({"tap": {"gamma": 0.25}, ...}).
    prefix : str
        Prepended to every key (used by the recursion).

    Returns
    -------
    dict
        {dotted key: value}, e.g. {"tap.gamma": 0.25}.
    """
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat_scene(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _attr_value(v):
    if isinstance(v, bool):
        return int(v)
    if v is None:
        return "none"
    if isinstance(v, (list, tuple)):
        return np.asarray(v) if len(v) else "[]"
    return v


def build_dataset(scene, seed, records, y_centres, positions, snapshots, checkpoint, diagnostics,
                  taps_requested, first_tap=0, reason=None):
    """Assemble a realization dataset (or a part) over taps first_tap .. first_tap + len(records) - 1.

    Parameters
    ----------
    scene : mapping
        The validated, resolved scene (stored as attributes and as YAML).
    seed : int
        The realization's seed.
    records : list of dict
        One dict per tap: the observables (OBSERVABLES, in their units), the
        diagnostics and `wall_time` (s); the profile variables (SCHEDULED) only in
        the records of profile taps.
    y_centres : array_like
        Profile bin centres, in d.
    positions : array_like
        (N, 3) sphere centres after the last tap, in d.
    snapshots : dict
        {tap: (N, 3) positions in d} of the snapshot taps.
    checkpoint : dict
        {name: array}: the model state after the last tap.
    diagnostics : dict
        {name: (units, long_name)} of the model's per-tap diagnostics.
    taps_requested : int
        Taps the realization is to have (its status is "complete" once they are in).
    first_tap : int
        The first tap of `records` (0 for a whole realization).
    reason : str, optional
        Why the run failed (status "failed").

    Returns
    -------
    xarray.Dataset
        As it will be on disk (CF-conformed, analysis.store.cf.conform).
    """
    taps = np.arange(first_tap, first_tap + len(records))
    data = {}
    for name, (units, long_name) in {**OBSERVABLES, **diagnostics}.items():
        values = np.array([r[name] for r in records])
        data[name] = xr.Variable("tap", values, {**cf.units_attrs(units), "long_name": long_name})
    kept = [r for r in records if "nu_profile" in r]
    profile_taps = np.array([t for t, r in zip(taps, records) if "nu_profile" in r], dtype=np.int64)
    n_bins = len(y_centres)
    for name, (units, long_name) in PROFILES.items():
        values = np.array([r[name] for r in kept], dtype=np.float32).reshape(len(kept), n_bins)
        data[name] = xr.Variable(("profile_tap", "y"), values, {**cf.units_attrs(units), "long_name": long_name})
    for name, (units, long_name) in DISTRIBUTIONS.items():
        values = np.array([r[name] for r in kept], dtype=np.float32).reshape(len(kept), MAX_CONTACTS)
        data[name] = xr.Variable(("profile_tap", "n_contacts"), values, {**cf.units_attrs(units), "long_name": long_name})
    if any("series_time" in r for r in records):
        length = max(len(r.get("series_time", ())) for r in records)

        def padded(name):
            out = np.full((len(records), length), np.nan)
            for k, r in enumerate(records):
                v = np.asarray(r.get(name, ()), dtype=np.float64)
                out[k, : len(v)] = v
            return out
        data["series_time"] = xr.Variable(("tap", "sample"), padded("series_time"),
                                          {"units": "s", "long_name": "simulated time since the start of the tap"})
        data["series_nu"] = xr.Variable(("tap", "sample"), padded("series_nu"),
                                        {"units": "1", "long_name": "bulk solids fraction during the tap (NaN: padding)"})
    data["position"] = xr.Variable(("particle", "xyz"), np.asarray(positions, dtype=np.float64),
                                   {**cf.units_attrs("d"), "long_name": "sphere centres after the last tap (y above the floor)"})
    snap_taps = sorted(snapshots)
    if snap_taps:
        data["snapshot_position"] = xr.Variable(
            ("snapshot", "particle", "xyz"), np.array([snapshots[t] for t in snap_taps]),
            {**cf.units_attrs("d"), "long_name": "sphere centres at the snapshot taps"})
    for name, arr in checkpoint.items():
        arr = np.asarray(arr)
        dims = tuple(f"{CHECKPOINT_PREFIX}{name}_{k}" for k in range(arr.ndim))
        data[CHECKPOINT_PREFIX + name] = xr.Variable(dims, arr, {"long_name": f"checkpoint state: {name}"})
    coords = {
        "tap": ("tap", taps, {"long_name": "tap number (0 = initial state)"}),
        "profile_tap": ("profile_tap", profile_taps, {"long_name": "taps whose profiles are kept (observe.profiles)"}),
        "y": ("y", np.asarray(y_centres), {**cf.units_attrs("d"), "long_name": "height of the bin centre above the floor"}),
        "n_contacts": ("n_contacts", np.arange(MAX_CONTACTS), {"long_name": "contacts per sphere (last bin: or more)"}),
        "xyz": ("xyz", np.array(["x", "y", "z"])),
    }
    if snap_taps:
        coords["snapshot"] = ("snapshot", np.array(snap_taps), {"long_name": "tap of the snapshot"})
    last = int(first_tap + len(records) - 1)
    status = "failed" if reason else ("complete" if last >= taps_requested else "partial")
    attrs = {"title": f"taprelax {scene['model'].upper()} tapping realization",
             "model": scene["model"], "seed": int(seed), "n_particles": int(scene["n_particles"]),
             "first_tap": int(first_tap), "taps_done": last, "taps_requested": int(taps_requested),
             "status": status, "format_version": FORMAT_VERSION,
             "code_version": code_version(), "scene": yaml.safe_dump(scene, sort_keys=True),
             "Conventions": cf.CONVENTIONS, "source": f"taprelax {code_version()}",
             "history": f"written by taprelax {code_version()}", "comment": LENGTHS_COMMENT}
    if scene["model"] == "dem":
        attrs["sphere_diameter_m"] = float(scene["material"]["diameter"])
    if reason:
        attrs["reason"] = str(reason)
    attrs.update(scene_attrs(scene))
    attrs.update(cf.flat_attrs(library_versions(), "version"))
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    ds.attrs.update(cf.flat_attrs(cost_of(ds), "cost"))
    _flag_settles(ds)
    return cf.conform(ds)[0]    # as it will be on disk, so runs in memory and files read back agree


LENGTHS_COMMENT = ("Lengths are in sphere diameters d: units '1' with nondimensional_unit 'd' (DEM: d in metres "
                   "is sphere_diameter_m); potential energies are in m g d (nondimensional_unit 'm g d').  "
                   "Scene parameters are the attributes named by their dotted keys with each dot written as two "
                   "underscores (tap__gamma is tap.gamma); the whole scene is the attribute scene (YAML).")


def scene_attrs(scene):
    """The file attributes of a scene's parameters (`tap.gamma` -> `tap__gamma`, analysis.store.cf).

    Parameters
    ----------
    scene : mapping
        A nested scene.

    Returns
    -------
    dict
        {CF attribute name: value} of every parameter but those stored on their own
        (model, n_particles, seed, taps); booleans as 0/1, None as "none", lists as arrays.
    """
    return {cf.attr_name(key): _attr_value(value) for key, value in flat_scene(scene).items()
            if key not in ("model", "n_particles", "seed", "taps")}


def cost_of(ds):
    """The cost of a realization dataset, from its per-tap variables.

    Parameters
    ----------
    ds : xarray.Dataset
        A realization dataset.

    Returns
    -------
    dict
        {"wall_time_total": s, and "mc_steps_total" or "dem_steps_total": steps}.
    """
    cost = {"wall_time_total": float(ds["wall_time"].values.sum())}
    for name in ("mc_steps", "dem_steps"):
        if name in ds:
            cost[name.replace("_steps", "_steps_total")] = int(ds[name].values.sum())
    return cost


def encoding(ds):
    """The storage of a realization dataset: chunked and compressed.

    Parameters
    ----------
    ds : xarray.Dataset
        A realization dataset.

    Returns
    -------
    dict
        {variable: netCDF4 encoding}: zlib and shuffle (COMPRESSION), per-tap and
        per-profile-tap variables in chunks of TAP_CHUNK taps.
    """
    enc = {}
    for name, var in {**ds.data_vars, **ds.coords}.items():
        if var.dtype.kind not in "fiub" or var.ndim == 0 or var.size == 0:
            continue
        chunks = tuple(min(n, TAP_CHUNK) if dim in ("tap", "profile_tap") else n for dim, n in zip(var.dims, var.shape))
        enc[name] = {**COMPRESSION, "chunksizes": chunks}
    return enc


def write_realization(ds, path):
    """Write a realization file or part, compressed, atomically (analysis.store.files).

    Parameters
    ----------
    ds : xarray.Dataset
        A realization dataset (`build_dataset`, `combine`).
    path : path
        The file to write; its lock is taken unless this process holds it.
    """
    ds.attrs[CHECKSUM_ATTR] = data_checksum(ds)
    write_atomic(ds, path, encoding=encoding(ds))


def data_checksum(ds):
    """The SHA-256 of a realization dataset's numeric data, as it reads back from its file.

    Every numeric variable and coordinate (per-tap and per-profile-tap variables,
    positions, snapshots, the checkpoint) but `wall_time` enters by name, shape and
    values, taken as float64 with every NaN the same NaN, so that the values decide it
    and not their storage (int32 or float64, the NaN bits netCDF gives back); attributes
    do not enter.  Without the wall time, two runs of one realization record the same
    checksum.

    Parameters
    ----------
    ds : xarray.Dataset
        A realization dataset or part.

    Returns
    -------
    str
        The hexadecimal digest."""
    return digest({str(name): var.values for name, var in ds.variables.items()})


def digest(variables):
    """`data_checksum` of {name: values}: every numeric array but `wall_time`, by name.

    Parameters
    ----------
    variables : mapping
        {variable name: array_like} as read back from a file.

    Returns
    -------
    str
        The hexadecimal digest."""
    digest = hashlib.sha256()
    for name in sorted(variables):
        values = np.asarray(variables[name])
        if values.dtype.kind not in "fiub" or name == "wall_time":
            continue
        values = np.array(values, dtype=np.float64, order="C")        # a copy: the dataset is left as it is
        values[np.isnan(values)] = np.nan
        digest.update(f"{name}{values.shape};".encode())
        digest.update(values.tobytes())
    return digest.hexdigest()


def checksum_problem(ds):
    """Why the data of a dataset read from a realization file are not those it was written
    with, or None.

    Parameters
    ----------
    ds : xarray.Dataset
        A realization file or part, loaded.

    Returns
    -------
    str or None
        The reason, worded to follow the file's name; None when the data match the
        recorded `data_sha256` or the file records none (it was written by another tool,
        or by a taprelax before the checksum was recorded)."""
    recorded = ds.attrs.get(CHECKSUM_ATTR)
    if recorded is None or str(recorded) == data_checksum(ds):
        return None
    return CHANGED


def open_realization(path):
    """The realization file (or part) at `path`, loaded into memory.

    Parameters
    ----------
    path : path
        A realization file or part.

    Returns
    -------
    xarray.Dataset

    Raises
    ------
    FileNotFoundError
        When there is no file at the path.
    RealizationFormatError
        When it is not a readable netCDF file, not a realization or of another
        format version (the message says how to regenerate it), or when its data do
        not match the checksum recorded in it (`checksum_problem`).
    """
    path = Path(path)
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as exc:
        raise RealizationFormatError(f"{path} is not a readable netCDF file ({exc})") from None
    check_format(ds, path)
    problem = checksum_problem(ds)
    if problem:
        raise RealizationFormatError(f"{path} {problem}")
    return ds


# the global attributes every realization file and part records, which reading them relies on
REQUIRED_ATTRS = ("scene", "seed", "first_tap", "taps_done", "taps_requested", "status")


def check_format(ds, path):
    """Refuse a dataset that is not a realization of this format.

    Parameters
    ----------
    ds : xarray.Dataset or dict
        A dataset read from `path`, or its global attributes.
    path : path
        Its file, for the message.

    Raises
    ------
    RealizationFormatError
        Without one of the attributes every realization records (REQUIRED_ATTRS), naming
        the first missing one, or of another format version.
    """
    attrs = ds if isinstance(ds, dict) else ds.attrs
    missing = [name for name in REQUIRED_ATTRS if name not in attrs]
    if missing:
        raise RealizationFormatError(f"{path} is not a taprelax realization file (no {missing[0]} attribute)")
    version = int(attrs.get("format_version", 1))
    if version != FORMAT_VERSION:
        raise RealizationFormatError(
            f"{path} has realization format {version}, this taprelax reads format {FORMAT_VERSION} "
            "(CF-1.8 names, types and units): regenerate it (delete the file and rerun the "
            "workflow, or run `taprelax simulate` again for it)")


def combine(parts):
    """One realization dataset from contiguous parts.

    Per-tap, per-profile-tap and snapshot variables are concatenated, the state and
    the final positions are the last part's: bit for bit the dataset one
    uninterrupted run would have written.

    Parameters
    ----------
    parts : list of xarray.Dataset
        Parts of one realization (same scene but for `taps`, same seed), in tap order,
        each starting at the tap after the previous one's last.

    Returns
    -------
    xarray.Dataset
        Status "failed" (with the first failed part's reason) if a part failed, else
        "complete" or "partial"; its cost attributes are those of all taps.

    Raises
    ------
    ValueError
        When there are no parts, they are not contiguous or of different realizations.
    """
    if not parts:
        raise ValueError("no parts to combine")
    for a, b in zip(parts, parts[1:]):
        if int(b.attrs["first_tap"]) != int(a.attrs["taps_done"]) + 1:
            raise ValueError(f"parts are not contiguous: taps {a.attrs['first_tap']}..{a.attrs['taps_done']} "
                             f"then {b.attrs['first_tap']}..{b.attrs['taps_done']}")
        if without_taps(a.attrs["scene"]) != without_taps(b.attrs["scene"]) or a.attrs["seed"] != b.attrs["seed"]:
            raise ValueError("parts of different realizations (scene or seed differ)")
    last = parts[-1]
    pieces = [last[[v for v in last.data_vars if not last[v].dims or last[v].dims[0] not in ALONG]]]
    samples = max(p.sizes.get("sample", 0) for p in parts)
    for dim in ALONG:
        names = sorted({v for p in parts for v in p.data_vars if p[v].dims and p[v].dims[0] == dim})
        having = [_pad_samples(p[names], samples) for p in parts if names and all(v in p for v in names)]
        if having:
            pieces.append(xr.concat(having, dim=dim, data_vars="all", coords="minimal", compat="override",
                                    join="exact", combine_attrs="override"))
    out = xr.merge(pieces, combine_attrs="override", join="exact", compat="no_conflicts")
    out.attrs = dict(last.attrs)
    out.attrs["first_tap"] = int(parts[0].attrs["first_tap"])
    out.attrs.pop("reason", None)
    out.attrs.pop(CHECKSUM_ATTR, None)        # the last part's: the combined data get their own when written
    reasons = [p.attrs["reason"] for p in parts if p.attrs.get("status") == "failed"]
    if reasons:
        out.attrs.update(status="failed", reason=reasons[0])
    else:
        out.attrs["status"] = "complete" if out.attrs["taps_done"] >= out.attrs["taps_requested"] else "partial"
    out.attrs.update(cf.flat_attrs(cost_of(out), "cost"))
    _flag_settles(out)
    return out


ALONG = ("tap", "profile_tap", "snapshot")     # the dimensions parts are concatenated along


def without_taps(scene_yaml):
    """The scene of a part without its top-level tap count: parts of one realization end at
    different taps.  Compared as text, so that a combine of many parts parses no YAML.

    Parameters
    ----------
    scene_yaml : str
        A file's `scene` attribute (YAML, sorted keys).

    Returns
    -------
    str"""
    return re.sub(r"(?m)^taps: .*\n", "", scene_yaml)


def _pad_samples(ds, length):
    if "sample" not in ds.dims:
        return ds
    extra = length - ds.sizes["sample"]
    return ds.pad(sample=(0, extra), constant_values=np.nan) if extra else ds


def settle_warning(ds):
    """What a dataset's MC settles did not reach, or None.

    Parameters
    ----------
    ds : xarray.Dataset
        A realization dataset or part.

    Returns
    -------
    str or None
        A sentence when every settle of its taps (those with `mc_steps` > 0) stopped at
        its step budget (`mc_budget_hit`), unconverged; None otherwise, for DEM and when
        no tap settled."""
    if "mc_budget_hit" not in ds or "mc_steps" not in ds:
        return None
    settled = np.asarray(ds["mc_steps"].values) > 0
    hit = np.asarray(ds["mc_budget_hit"].values)[settled]
    if not hit.size or not np.all(hit == 1):
        return None
    taps = np.asarray(ds["tap"].values)[settled]
    return (f"every settle of taps {int(taps[0])}..{int(taps[-1])} stopped at its step budget (mc_budget_hit = 1): "
            "the bed never came to rest, so its observables are not those of a settled bed (raise "
            "settle.max_steps_per_particle, or check the initial bed)")


def _flag_settles(ds):
    """Set (or clear) the dataset's `warning` attribute by `settle_warning`, in place."""
    ds.attrs.pop(WARNING_ATTR, None)
    warning = settle_warning(ds)
    if warning:
        ds.attrs[WARNING_ATTR] = warning


def state_of(ds):
    """The model state after the last tap of a realization dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        A realization dataset or part.

    Returns
    -------
    dict
        {name: array} of its `checkpoint__<name>` variables (what `Simulation.restore` takes).
    """
    checkpoint = {v[len(CHECKPOINT_PREFIX):]: ds[v].values for v in ds.data_vars if v.startswith(CHECKPOINT_PREFIX)}
    return checkpoint
