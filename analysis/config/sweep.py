"""Sweeps: named scenes expanded over swept scene keys and seeds.

A sweep configuration (config/*.yaml, schema analysis/config/schemas/sweeps.schema.yaml)
names sweeps; each gives a scene file, fixed overrides (`set`), swept keys
(lists or ranges), seeds and taps.  Every combination of swept values is a
*point*, written in paths as `key~value/...` (Snakemake's Paramspace), and
every (point, seed) is one realization.  Every realization's scene is
validated here, before any job runs.
"""
import itertools
from importlib import resources
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import yaml

from analysis.config.scene import SceneError, load, read_yaml

# keys that describe the same thing in different ways: setting one removes the others
# from the scene ((Gamma, f) or (a/d, f) for a drive; gamma, lam or match_gamma for a tap)
ALTERNATES = [("drive.Gamma", "drive.amplitude_over_d"), ("tap.gamma", "tap.lam", "tap.match_gamma")]


def expand_values(spec):
    """A list, or a range {start, stop, num[, log]} / {start, stop, step} (stop included)."""
    if isinstance(spec, list):
        return spec
    if "num" in spec:
        if spec.get("log"):
            values = np.geomspace(spec["start"], spec["stop"], spec["num"])
        else:
            values = np.linspace(spec["start"], spec["stop"], spec["num"])
    else:
        n = int(np.floor((spec["stop"] - spec["start"]) / spec["step"] + 1e-9)) + 1
        values = spec["start"] + spec["step"] * np.arange(n)
    return [float(f"{v:.12g}") for v in values]


def column_names(keys):
    """Short, path-safe column names: the last part of each dotted key, unless that is ambiguous."""
    last = [k.split(".")[-1] for k in keys]
    return {k: (s if last.count(s) == 1 else k.replace(".", "_")) for k, s in zip(keys, last)}


def _scene_sets(fixed, point):
    """Scene overrides for fixed values plus a point; a key of an ALTERNATES group set here
    removes (value None) the other keys of its group unless they are set here too."""
    merged = {**fixed, **point}
    for group in ALTERNATES:
        given = [k for k in group if k in merged]
        if given:
            for k in group:
                merged.setdefault(k, None)
    return merged


@dataclass
class Sweep:
    name: str
    scene_path: str
    fixed: dict
    keys: dict              # column name -> dotted scene key
    table: pd.DataFrame     # one row per realization: swept columns + seed
    taps: int
    analyses: list
    options: dict = field(default_factory=dict)  # analysis kind -> keyword options
    model: str = ""
    scenes: dict = field(default_factory=dict)   # path pattern -> validated scene
    sets: dict = field(default_factory=dict)     # path pattern -> ["key=value", ...] scene overrides
    seeds: dict = field(default_factory=dict)    # path pattern -> seed
    segments: dict = field(default_factory=dict)  # path pattern -> [(first tap, last tap), ...], one per job

    @property
    def swept(self):
        return [c for c in self.table.columns if c != "seed"]

    def space(self):
        from snakemake.utils import Paramspace
        return Paramspace(self.table, filename_params=["seed"])

    def point_of(self, row):
        return {self.keys[c]: _plain(row[c]) for c in self.swept}


def _plain(value):
    return value.item() if isinstance(value, np.generic) else value


def _overrides(mapping):
    out = []
    for k, v in mapping.items():
        if v is None:
            out.append(f"{k}=null")
            continue
        out.append(f"{k}={yaml.safe_dump(v, default_flow_style=True).strip().removesuffix('...').strip()}")
    return out


def nice_floor(x):
    """The largest 1, 2 or 5 x 10^k not above x (at least 1)."""
    if x < 1:
        return 1
    k = 10 ** int(np.floor(np.log10(x)))
    return int(max(m * k for m in (1, 2, 5) if m * k <= x))


def segment_taps(segment, scene, seconds_per_tap=None):
    """Taps per job for a `segment` spec ({taps: K} or {hours: H}) and a scene; None: no
    limit.  Hours need `seconds_per_tap(scene)`, the cost estimate (analysis.run.cost)."""
    if not segment:
        return None
    if "taps" in segment:
        return int(segment["taps"])
    if seconds_per_tap is None:
        raise SceneError("segment: {hours: ...} needs a cost estimate (load_sweeps(..., seconds_per_tap=...))")
    return nice_floor(segment["hours"] * 3600.0 / seconds_per_tap(scene))


def segment_bounds(taps, per_segment):
    """[(first, last), ...]: taps 0..per_segment, then per_segment more each, the last one ending at `taps`."""
    if per_segment is None or taps <= per_segment:
        return [(0, taps)]
    ends = list(range(per_segment, taps, per_segment)) + [taps]
    return [(0 if k == 0 else ends[k - 1] + 1, e) for k, e in enumerate(ends)]


def load_sweeps(config: dict, seconds_per_tap=None):
    """Sweeps of a (schema-validated) configuration; every realization's scene is checked."""
    sweeps = {}
    for name, spec in config.get("sweeps", {}).items():
        swept = {k: expand_values(v) for k, v in (spec.get("sweep") or {}).items()}
        keys = list(swept)
        cols = column_names(keys)
        seeds = spec["seeds"]
        seeds = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
        rows = [dict({cols[k]: v for k, v in zip(keys, values)}, seed=s)
                for values in itertools.product(*swept.values()) for s in seeds]
        table = pd.DataFrame(rows, columns=[cols[k] for k in keys] + ["seed"])
        sw = Sweep(name=name, scene_path=spec["scene"], fixed=dict(spec.get("set") or {}),
                   keys={c: k for k, c in cols.items()}, table=table, taps=spec["taps"],
                   analyses=list(spec.get("analyses", ["nu_vs_tap"])), options=dict(spec.get("options") or {}))
        space = sw.space()
        for pattern, (_, row) in zip(space.instance_patterns, table.iterrows()):
            sets = _overrides(_scene_sets(sw.fixed, sw.point_of(row)))
            try:
                scene = load(spec["scene"], sets)
            except SceneError as exc:
                raise SceneError(f"sweep '{name}', realization {pattern}: {exc}") from None
            sw.scenes[pattern], sw.sets[pattern], sw.seeds[pattern] = scene, sets, int(row["seed"])
            sw.segments[pattern] = segment_bounds(sw.taps, segment_taps(spec.get("segment", config.get("segment")),
                                                                        scene, seconds_per_tap))
            sw.model = scene["model"]
        sweeps[name] = sw
    return sweeps


def load_config(path, seconds_per_tap=None):
    """Read and validate a sweep configuration file (schema, then every scene)."""
    import jsonschema
    with open(path) as fh:
        config = read_yaml(fh) or {}
    schema = yaml.safe_load(resources.files("analysis.config").joinpath("schemas/sweeps.schema.yaml").read_text())
    errors = sorted(jsonschema.Draft202012Validator(schema).iter_errors(config), key=lambda e: list(e.absolute_path))
    if errors:
        lines = [f"  {'.'.join(map(str, e.absolute_path)) or '(top level)'}: {e.message}" for e in errors]
        raise SceneError(f"invalid sweep configuration {path}:\n" + "\n".join(lines))
    return config, load_sweeps(config, seconds_per_tap)
