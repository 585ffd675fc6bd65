"""Scenes: the YAML that states one realization's physics and outputs.

A scene is validated against analysis/config/schemas/scene.schema.yaml (unknown keys
and bad values fail at once, naming the key), its defaults are filled in, and
checks the schema cannot express (a crystal that must tile the box, a step
size wider than the box, ...) follow.  The schema is the one source of
defaults, model-specific ones included (its `allOf` branches).
`analysis.config.build` turns a validated scene into a simulation.
"""
import copy
import functools
import re
from importlib import resources

import jsonschema
import yaml

from simcore.box import Box

MODEL_SECTIONS = {"mc": ("tap", "settle", "pour"),
                  "dem": ("material", "drive", "integrator", "record", "pour")}
MODEL_ONLY = {"mc": ("tap", "settle"), "dem": ("material", "gravity", "drive", "integrator", "record")}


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


@functools.lru_cache(maxsize=1)   # parsed once per process: a sweep validates hundreds of scenes
def _schema():
    text = resources.files("analysis.config").joinpath("schemas/scene.schema.yaml").read_text()
    return read_yaml(text)


@functools.lru_cache(maxsize=1)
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
    errors = sorted(_validator_with_defaults().iter_errors(scene), key=lambda e: list(e.absolute_path))
    if errors:
        lines = [f"  {_key_of(e)}: {e.message}" for e in errors]
        raise SceneError("invalid scene:\n" + "\n".join(lines))
    _check_semantics(scene)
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
        if scene["pour"]["delta0"] > half_box:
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
