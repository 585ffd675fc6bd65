"""Scenes: the YAML that states one realization's physics and outputs.

A scene is validated against analysis/config/schemas/scene.schema.yaml (unknown keys
and bad values fail at once, naming the key), its defaults are filled in, and
checks the schema cannot express (a crystal that must tile the box, a step
size wider than the box, ...) follow.  `build_simulation` turns a validated
scene into a simcore simulation object.
"""
import copy
import math
import re
from importlib import resources

import jsonschema
import numpy as np
import yaml

from simcore.box import Box

MODEL_SECTIONS = {"mc": ("tap", "settle", "pour"),
                  "dem": ("material", "drive", "integrator", "record", "pour")}
MODEL_ONLY = {"mc": ("tap", "settle"), "dem": ("material", "gravity", "drive", "integrator", "record")}
REFERENCE_N = 3456
REFERENCE_CHECK_INTERVAL = 1_000_000     # steps, for N = 3456 (about 289 per particle)
DEFAULT_MAX_STEPS_PER_PARTICLE = 50_000


class _Loader(yaml.SafeLoader):
    """PyYAML reads YAML 1.1, where 1.0e5 (no exponent sign) is a string; read it as YAML 1.2 does."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                   |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                   |\.[0-9_]+(?:[eE][-+][0-9]+)?
                   |[-+]?\.(?:inf|Inf|INF)
                   |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def read_yaml(text_or_stream):
    """YAML with 1.2 number syntax (1e5 and 1.0e5 are numbers)."""
    return yaml.load(text_or_stream, Loader=_Loader)


class SceneError(ValueError):
    """A scene that cannot be run; the message names the key and the problem."""


def _schema():
    text = resources.files("analysis.config").joinpath("schemas/scene.schema.yaml").read_text()
    return read_yaml(text)


def _validator_with_defaults():
    # jsonschema's documented recipe: fill "default"s while validating "properties"
    base = jsonschema.Draft202012Validator
    validate_properties = base.VALIDATORS["properties"]

    def set_defaults(validator, properties, instance, schema):
        if isinstance(instance, dict):
            for name, sub in properties.items():
                if isinstance(sub, dict) and "default" in sub:
                    instance.setdefault(name, copy.deepcopy(sub["default"]))
        yield from validate_properties(validator, properties, instance, schema)

    return jsonschema.validators.extend(base, {"properties": set_defaults})(_schema())


def _key_of(error):
    """The dotted key an error is about (for unknown keys: the section holding them)."""
    return ".".join(str(p) for p in error.absolute_path) or "(top level)"


def apply_overrides(scene: dict, overrides) -> dict:
    """Apply `key.sub=value` strings (values parsed as YAML) to a copy of the scene;
    `key=null` removes the key."""
    out = copy.deepcopy(scene)
    for item in overrides or ():
        if "=" not in item:
            raise SceneError(f"--set expects key=value, got {item!r}")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise SceneError(f"--set {key}: '{p}' is not a section")
        value = read_yaml(text)
        if value is None:
            node.pop(parts[-1], None)
        else:
            node[parts[-1]] = value
    return out


def validate(scene: dict) -> dict:
    """Validate a scene dict and return it with every default filled in."""
    if not isinstance(scene, dict):
        raise SceneError("a scene must be a mapping of keys to values")
    scene = copy.deepcopy(scene)
    model = scene.get("model")
    for other, sections in MODEL_ONLY.items():
        if model in MODEL_ONLY and other != model:
            for section in sections:
                if section in scene:
                    raise SceneError(f"invalid scene:\n  {section}: only for {other.upper()} scenes, "
                                     f"this scene has model '{model}'")
    for section in MODEL_SECTIONS.get(model, ()):
        scene.setdefault(section, {})
    if model == "dem":
        scene.setdefault("gravity", 9.81)
    errors = sorted(_validator_with_defaults().iter_errors(scene), key=lambda e: list(e.absolute_path))
    if errors:
        lines = [f"  {_key_of(e)}: {e.message}" for e in errors]
        raise SceneError("invalid scene:\n" + "\n".join(lines))
    _check_semantics(scene)
    pour_defaults = {"mc": {"delta0": 0.5}, "dem": {"ke_threshold": 1.0e-8, "max_time": 10.0}}[model]
    for key, value in pour_defaults.items():
        scene["pour"].setdefault(key, value)
    return scene


def load(path, overrides=()) -> dict:
    try:
        with open(path) as fh:
            raw = read_yaml(fh)
    except FileNotFoundError:
        raise SceneError(f"scene file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise SceneError(f"scene file {path} is not valid YAML: {exc}") from None
    return validate(apply_overrides(raw or {}, overrides))


def _check_semantics(scene):
    n = scene["n_particles"]
    box = Box(scene["box"]["lx"], scene["box"]["lz"])
    ini = scene["initial"]
    if ini["state"] == "crystal":
        lx, lz = box.lx, box.lz
        if lx != int(lx) or lz != int(lz) or n % (int(lx) * int(lz)):
            raise SceneError(
                f"initial.state: crystal needs integer box sides and n_particles a multiple of "
                f"lx*lz (square layers of lx x lz spheres); got lx={lx}, lz={lz}, n_particles={n}")
    if ini["state"] == "file" and "path" not in ini:
        raise SceneError("initial.path: required when initial.state is 'file'")
    if scene["model"] == "mc":
        tap = scene["tap"]
        if tap["mode"] == "lift":
            if "gamma" not in tap:
                raise SceneError("tap.gamma: required for tap.mode 'lift'")
            if "lam" in tap or "match_gamma" in tap:
                raise SceneError("tap.lam / tap.match_gamma: only for tap.mode 'dilation'")
        else:
            if ("lam" in tap) == ("match_gamma" in tap):
                raise SceneError("tap: dilation needs exactly one of tap.lam and tap.match_gamma")
            if "gamma" in tap:
                raise SceneError("tap.gamma: only for tap.mode 'lift' (use tap.match_gamma for dilation)")
        st = scene["settle"]
        half_box = 0.5 * min(box.lx, box.lz)
        for key in ("delta0",):
            if st[key] > half_box:
                raise SceneError(f"settle.{key} = {st[key]} exceeds half the box width ({half_box} d): "
                                 "a trial move could wrap more than once")
        if scene["pour"].get("delta0", 0.5) > half_box:
            raise SceneError(f"pour.delta0 = {scene['pour']['delta0']} exceeds half the box width ({half_box} d)")
        if st["delta_min"] > st["delta0"]:
            raise SceneError(f"settle.delta_min = {st['delta_min']} exceeds settle.delta0 = {st['delta0']}")
        for a, b in (("check_interval", "check_interval_per_particle"), ("max_steps", "max_steps_per_particle")):
            if a in st and b in st:
                raise SceneError(f"settle: give {a} or {b}, not both")
        for key in ("ke_threshold", "max_time"):
            if key in scene["pour"]:
                raise SceneError(f"pour.{key}: DEM only")
    else:
        drv = scene["drive"]
        if ("amplitude_over_d" in drv) == ("Gamma" in drv):
            raise SceneError("drive: give exactly one of drive.amplitude_over_d and drive.Gamma")
        if drv["mode"] == "vibration" and drv.get("duration") is None:
            raise SceneError("drive.duration: required for drive.mode 'vibration'")
        if "delta0" in scene["pour"]:
            raise SceneError("pour.delta0: MC only")


def settle_counts(scene):
    """(check_interval, max_steps) in steps, resolving the per-particle forms."""
    n = scene["n_particles"]
    st = scene["settle"]
    if "check_interval" in st:
        check = st["check_interval"]
    elif "check_interval_per_particle" in st:
        check = st["check_interval_per_particle"] * n
    else:
        check = REFERENCE_CHECK_INTERVAL * n / REFERENCE_N
    if "max_steps" in st:
        budget = st["max_steps"]
    else:
        budget = st.get("max_steps_per_particle", DEFAULT_MAX_STEPS_PER_PARTICLE) * n
    return max(1, int(round(check))), max(1, int(round(budget)))


def profile_top(scene):
    top = scene["observe"]["profile_top"]
    if top == "auto":
        area = scene["box"]["lx"] * scene["box"]["lz"]
        top = math.ceil(scene["n_particles"] * math.pi / 6 / (area * 0.45) + 4.0)
    return float(top)


def observation_params(scene):
    from simcore.observables import ObservationParams
    ob = scene["observe"]
    return ObservationParams(lx=float(scene["box"]["lx"]), lz=float(scene["box"]["lz"]),
                             margin=ob["margin"], y_lo=ob["y_lo"], bin_width=ob["bin_width"],
                             profile_top=profile_top(scene), contact_cutoff=ob["contact_cutoff"])


def initial_positions_from_file(path, n):
    """Final positions (units of d) of a realization file, for initial.state = file."""
    import xarray as xr
    try:
        with xr.open_dataset(path) as ds:
            pos = np.array(ds["position"].values, dtype=np.float64)
    except FileNotFoundError:
        raise SceneError(f"initial.path: file not found: {path}") from None
    except KeyError:
        raise SceneError(f"initial.path: {path} has no 'position' variable") from None
    if pos.shape != (n, 3):
        raise SceneError(f"initial.path: {path} holds {pos.shape[0]} spheres, the scene asks for {n}")
    return pos


def build_simulation(scene):
    """A simcore simulation object for a validated scene."""
    if scene["model"] == "mc":
        from simcore import mc
        check, budget = settle_counts(scene)
        st = {k: v for k, v in scene["settle"].items()
              if k not in ("check_interval_per_particle", "max_steps_per_particle")}
        st.update(check_interval=check, max_steps=budget)
        try:
            settle = mc.SettleParams(**st)
        except ValueError as exc:
            raise SceneError(f"settle: {exc}") from None
        tap = scene["tap"]
        ini = scene["initial"]
        positions = None
        if ini["state"] == "file":
            positions = initial_positions_from_file(ini["path"], scene["n_particles"])
            dmin, ymin = mc.overlap_report(np.array(positions), scene["box"]["lx"], scene["box"]["lz"])
            if dmin < 1.0 - 1e-9 or ymin < 0.5 - 1e-9:
                raise SceneError(f"initial.path: {ini['path']} has overlapping spheres (closest centres "
                                 f"{dmin:.6f} d, lowest centre {ymin:.6f} d; hard spheres need >= 1 d and >= 0.5 d)")
        return mc.MCSimulation(
            n=scene["n_particles"], obs=observation_params(scene), settle=settle,
            tap=mc.TapParams(mode=tap["mode"], gamma=tap.get("gamma"), lam=tap.get("lam"),
                             match_gamma=tap.get("match_gamma")),
            initial=mc.InitialParams(state=ini["state"], fill_fraction=ini["fill_fraction"],
                                     pour_delta0=scene["pour"]["delta0"], settle=ini["settle"],
                                     positions=positions))
    from analysis.config.build import build_dem
    return build_dem(scene)
