"""The realization file: one realization as a self-describing netCDF4 dataset.

Dimensions: `tap` (0 = the initial state), `y` (profile bin centres, in d),
`n_contacts`, `particle`, `xyz`, and `snapshot` (taps whose positions were
asked for).  Every scene parameter is an attribute named by its dotted key
(`tap.gamma`), the full resolved scene is the attribute `scene` (YAML), and the
code and library versions are recorded.

The file is its own checkpoint: variables named `checkpoint__<name>` hold what
the model needs to continue (for MC the positions, for DEM also velocities and
contact history), so `--resume` continues from it bit for bit.  Files are
written atomically (analysis.store.files), so a killed job never leaves a
file that looks complete; `status` says "complete" only when all requested
taps are in.
"""
import functools
import platform
import subprocess
from pathlib import Path

import numpy as np
import xarray as xr
import yaml

import analysis
from simcore.observables import MAX_CONTACTS

CHECKPOINT_PREFIX = "checkpoint__"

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


@functools.lru_cache(maxsize=1)   # one git call per process, not one per file written
def code_version():
    """The package version, plus the git commit when run from a checkout."""
    here = Path(analysis.__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        if rev.returncode == 0 and rev.stdout.strip():
            return f"{analysis.__version__}+g{rev.stdout.strip()}"
    except (OSError, subprocess.SubprocessError):
        pass
    return analysis.__version__


@functools.lru_cache(maxsize=1)
def library_versions():
    import netCDF4
    import numba
    import scipy
    return {"python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__,
            "scipy": scipy.__version__, "xarray": xr.__version__, "netCDF4": netCDF4.__version__}


def flat_scene(d, prefix=""):
    """{dotted key: value} of a nested scene (`tap.gamma`), in the scene's order: the names
    of the file's attributes and of the catalog's parameters."""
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
                  taps_requested, cost=None):
    """Assemble the realization dataset.

    records: one dict per tap 0..n of observables, diagnostics and wall_time.
    snapshots: {tap: positions in d}.  checkpoint: {name: array}."""
    taps = np.arange(len(records))
    data = {}
    for name, (units, long_name) in {**OBSERVABLES, **diagnostics}.items():
        values = np.array([r[name] for r in records])
        data[name] = xr.Variable("tap", values, {"units": units, "long_name": long_name})
    for name, (units, long_name) in PROFILES.items():
        data[name] = xr.Variable(("tap", "y"), np.array([r[name] for r in records]),
                                 {"units": units, "long_name": long_name})
    data["coordination_distribution"] = xr.Variable(
        ("tap", "n_contacts"), np.array([r["coordination_distribution"] for r in records]),
        {"units": "1", "long_name": "distribution of sphere-sphere contacts of bulk spheres"})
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
                                   {"units": "d", "long_name": "final sphere centres (y above the floor)"})
    snap_taps = sorted(snapshots)
    if snap_taps:
        data["snapshot_position"] = xr.Variable(
            ("snapshot", "particle", "xyz"), np.array([snapshots[t] for t in snap_taps]),
            {"units": "d", "long_name": "sphere centres at the snapshot taps"})
    for name, arr in checkpoint.items():
        arr = np.asarray(arr)
        dims = tuple(f"{CHECKPOINT_PREFIX}{name}_{k}" for k in range(arr.ndim))
        data[CHECKPOINT_PREFIX + name] = xr.Variable(dims, arr, {"long_name": f"checkpoint state: {name}"})
    coords = {
        "tap": ("tap", taps, {"long_name": "tap number (0 = initial state)"}),
        "y": ("y", np.asarray(y_centres), {"units": "d", "long_name": "height of the bin centre above the floor"}),
        "n_contacts": ("n_contacts", np.arange(MAX_CONTACTS), {"long_name": "contacts per sphere (last bin: or more)"}),
        "xyz": ("xyz", np.array(["x", "y", "z"])),
    }
    if snap_taps:
        coords["snapshot"] = ("snapshot", np.array(snap_taps), {"long_name": "tap of the snapshot"})
    attrs = {"title": f"taprelax {scene['model'].upper()} tapping realization",
             "model": scene["model"], "seed": int(seed), "n_particles": int(scene["n_particles"]),
             "taps_done": int(len(records) - 1), "taps_requested": int(taps_requested),
             "status": "complete" if len(records) - 1 >= taps_requested else "partial",
             "code_version": code_version(), "scene": yaml.safe_dump(scene, sort_keys=True),
             "Conventions": "CF-1.10"}
    for key, value in flat_scene(scene).items():
        if key in ("model", "n_particles", "seed", "taps"):
            continue
        attrs[key] = _attr_value(value)
    attrs.update({f"version.{k}": v for k, v in library_versions().items()})
    if cost:
        attrs.update({f"cost.{k}": v for k, v in cost.items()})
    return xr.Dataset(data, coords=coords, attrs=attrs)


def final_positions(path):
    """The final sphere centres (N, 3), in d, of a realization file.
    Raises FileNotFoundError, or KeyError when the file holds no positions."""
    with xr.open_dataset(path) as ds:
        return np.array(ds["position"].values, dtype=np.float64)


def read_for_resume(path):
    """(scene, seed, records, snapshots, checkpoint) from a realization file."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        ds = ds.load()
    scene = yaml.safe_load(ds.attrs["scene"])
    seed = int(ds.attrs["seed"])
    per_tap = [v for v in ds.data_vars if ds[v].dims and ds[v].dims[0] == "tap"]
    records = []
    for t in range(ds.sizes["tap"]):
        rec = {v: ds[v].values[t] if ds[v].ndim > 1 else ds[v].values[t].item() for v in per_tap}
        for name in ("series_time", "series_nu"):
            if name in rec:
                rec[name] = rec[name][~np.isnan(ds["series_time"].values[t])]
        records.append(rec)
    snapshots = {}
    if "snapshot_position" in ds:
        for k, t in enumerate(ds["snapshot"].values):
            snapshots[int(t)] = ds["snapshot_position"].values[k]
    checkpoint = {v[len(CHECKPOINT_PREFIX):]: ds[v].values for v in ds.data_vars if v.startswith(CHECKPOINT_PREFIX)}
    return scene, seed, records, snapshots, checkpoint
