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
import math
import re
from dataclasses import dataclass, field, fields
from importlib import resources

import jsonschema
import yaml

from simcore.box import Box
from simcore.observables import MIN_REGION

from analysis.config.sections import (BedSource, DriveSpec, Initial, IntegratorSpec, Material, Observe, Pour,
                                      ProfileSchedule, RecordSpec, Settle, Tap)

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


MAX_YAML_BYTES = 1 << 20        # a scene or sweep configuration is a few kB; refuse anything above 1 MiB
MAX_YAML_NODES = 100_000        # nodes after expanding aliases: bounds a "billion laughs" alias bomb


def _construct_mapping(loader, node, deep=False):
    """A mapping that refuses a key given twice (YAML says keys are unique; PyYAML keeps the last)."""
    loader.flatten_mapping(node)
    seen = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(None, None, f"unhashable key {key!r}", key_node.start_mark)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key '{key}' (first given at line {seen[key].line + 1})",
                key_node.start_mark)
        seen[key] = key_node.start_mark
    return yaml.SafeLoader.construct_mapping(loader, node, deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def _expanded_size(node, memo, limit):
    """Nodes of the document once every alias is expanded (memoised: the graph is shared)."""
    key = id(node)
    if key in memo:
        return memo[key]
    memo[key] = limit + 1          # a node reached again while being counted: a cycle, too big
    if isinstance(node, yaml.SequenceNode):
        size = 1 + sum(_expanded_size(n, memo, limit) for n in node.value)
    elif isinstance(node, yaml.MappingNode):
        size = 1 + sum(_expanded_size(k, memo, limit) + _expanded_size(v, memo, limit) for k, v in node.value)
    else:
        size = 1
    memo[key] = size = min(size, limit + 1)
    return size


def read_yaml(text_or_stream):
    """YAML with 1.2 number syntax (1e5 and 1.0e5 are numbers), keys unique, at most
    MAX_YAML_BYTES long and MAX_YAML_NODES nodes with aliases expanded."""
    text = text_or_stream if isinstance(text_or_stream, (str, bytes)) else text_or_stream.read(MAX_YAML_BYTES + 1)
    if len(text) > MAX_YAML_BYTES:
        raise yaml.YAMLError(f"longer than {MAX_YAML_BYTES} bytes")
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded_size(node, {}, MAX_YAML_NODES) > MAX_YAML_NODES:
            raise yaml.YAMLError(f"more than {MAX_YAML_NODES} values once its aliases (*name) are expanded")
        return loader.construct_document(node)
    finally:
        loader.dispose()


def read_yaml_file(path, what="scene file"):
    """A YAML file read with read_yaml; every way it can be unreadable is a SceneError naming it."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_YAML_BYTES + 1)
    except FileNotFoundError:
        raise SceneError(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise SceneError(f"{what} {path} is a directory, not a YAML file") from None
    except OSError as exc:
        raise SceneError(f"{what} {path} cannot be read: {exc.strerror or exc}") from None
    if len(data) > MAX_YAML_BYTES:
        raise SceneError(f"{what} {path} is longer than {MAX_YAML_BYTES} bytes: not a scene or sweep configuration")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise SceneError(f"{what} {path} is not a text (UTF-8) file") from None
    if "\x00" in text:
        raise SceneError(f"{what} {path} is not a text file (it holds NUL bytes)")
    try:
        return read_yaml(text)
    except yaml.YAMLError as exc:
        raise SceneError(f"{what} {path} is not valid YAML: {_short(exc)}") from None
    except RecursionError:
        raise SceneError(f"{what} {path} nests too deeply") from None


def _short(exc, limit=300):
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit] + " ..."


class SceneError(ValueError):
    """A scene that cannot be run; the message names the key and the problem."""


@functools.lru_cache(maxsize=1)   # parsed once per process: a sweep validates hundreds of scenes
def _schema():
    text = resources.files("analysis.config").joinpath("schemas/scene.schema.yaml").read_text()
    return read_yaml(text)


def key_units(key):
    """The units the scene schema gives a dotted scene key ("d", "Hz", "1", ...; see its
    `units` entries), None for a key it gives none (a count, a name, a flag)."""
    node = {"properties": _schema()["properties"]}
    for part in str(key).split("."):
        node = (node.get("properties") or {}).get(part)
        if not isinstance(node, dict):
            return None
    return node.get("units")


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


_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def apply_overrides(scene: dict, overrides) -> dict:
    """Apply `key.sub=value` strings (values parsed as YAML) to a copy of the scene;
    `key=null` removes the key."""
    out = copy.deepcopy(scene)
    for item in overrides or ():
        if "=" not in item:
            raise SceneError(f"--set expects key=value, got {item!r}")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not all(_KEY.match(p) for p in parts):
            raise SceneError(f"--set '{key}': not a scene key (dotted names of letters, digits and _, "
                             "e.g. tap.gamma)")
        try:
            value = read_yaml(text)
        except yaml.YAMLError as exc:
            raise SceneError(f"--set {key}: the value {text[:80]!r} is not valid YAML: {_short(exc)}") from None
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise SceneError(f"--set {key}: '{p}' is not a section")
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
    if not isinstance(model, str):      # a mapping or list is unhashable: the schema names it below
        model = None
    for other, sections in MODEL_ONLY.items():
        if model in MODEL_ONLY and other != model:
            for section in sections:
                if section in scene:
                    raise SceneError(f"invalid scene:\n  {section}: only for {other.upper()} scenes, "
                                     f"this scene has model '{model}'")
    for section in MODEL_SECTIONS.get(model, ()):
        scene.setdefault(section, {})
    _initial_shorthand(scene)
    bad = [f"  {key}: {value!r} is not a finite number" for key, value in _leaves(scene)
           if isinstance(value, float) and not math.isfinite(value) and (key, value) not in ALLOWED_NON_FINITE]
    if bad:
        raise SceneError("invalid scene:\n" + "\n".join(bad)
                         + ("\n  (only settle.beta may be .inf)" if any(k.startswith("  settle.beta") for k in bad) else ""))
    given_drive = dict(scene.get("drive") or {}) if isinstance(scene.get("drive"), dict) else {}
    errors = sorted(_validator_with_defaults().iter_errors(scene), key=lambda e: list(e.absolute_path))
    if errors:
        lines = [f"  {_key_of(e)}: {e.message}" for e in errors]
        raise SceneError("invalid scene:\n" + "\n".join(lines))
    _as_integers(scene, _schema())
    _check_semantics(scene)
    if model == "dem":
        _tap_timescale(scene["drive"], given_drive)
    return scene


DRIVE_INTENSITY = ("amplitude_over_d", "Gamma", "epsilon")    # a drive gives exactly one of them


def _tap_timescale(drive, given):
    """A tap is one half-sine pulse: its duration tau and frequency f are one quantity,
    f = 1/(2 tau).  drive.duration given for a tap sets drive.frequency (both given
    must agree); without it, duration stays null, meaning 1/(2f)."""
    if drive["mode"] != "tap" or drive.get("duration") is None:
        return
    tau = drive["duration"]
    f = 0.5 / tau
    if given.get("frequency") is not None and not math.isclose(given["frequency"], f, rel_tol=1e-9):
        raise SceneError(f"drive: over-determined: drive.frequency = {given['frequency']:g} Hz and drive.duration = "
                         f"{tau:g} s (a half-sine tap of duration tau has f = 1/(2 tau) = {f:g} Hz); give one of them")
    drive["frequency"] = f


def _initial_shorthand(scene):
    """initial: {file: PATH, tap: K} is initial: {state: file, path: PATH, tap: K}, whatever
    state the scene gave (so `--set initial.file=r.nc` starts any scene from r.nc)."""
    ini = scene.get("initial")
    if not isinstance(ini, dict) or "file" not in ini:
        return
    path = ini.pop("file")     # it names the state too (overriding a scene's `state: poured`)
    if "path" in ini and ini["path"] != path:
        raise SceneError("invalid scene:\n  initial.file: give initial.file or initial.path, not both")
    ini.update(state="file", path=path)


ALLOWED_NON_FINITE = {("settle.beta", math.inf)}   # beta = .inf: only moves that do not raise a sphere


def _leaves(node, prefix=""):
    """(dotted key, value) of every value of a nested scene, list items as key[i]."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(node, (list, tuple)):
        for i, v in enumerate(node):
            yield from _leaves(v, f"{prefix}[{i}]")
    else:
        yield prefix, node


def _as_integers(node, schema):
    """An integer key given as a float with an integral value (n_particles: 72.0, 1e4) is
    accepted by JSON Schema; make it the int the simulation needs."""
    if isinstance(node, dict):
        props = schema.get("properties", {})
        for k, v in node.items():
            sub = props.get(k)
            if not isinstance(sub, dict):
                continue
            types = sub.get("type")
            if (types == "integer" or (isinstance(types, list) and "integer" in types)) and isinstance(v, float):
                node[k] = int(v)
            else:
                _as_integers(v, sub)
    elif isinstance(node, list) and isinstance(schema.get("items"), dict):
        items = schema["items"]
        for i, v in enumerate(node):
            if items.get("type") == "integer" and isinstance(v, float):
                node[i] = int(v)
            else:
                _as_integers(v, items)


def read_scene(path) -> dict:
    """A scene file's mapping as written (not validated): what `load` validates, read once
    where one file gives many scenes (a sweep)."""
    raw = read_yaml_file(path, "scene file")
    if raw is not None and not isinstance(raw, dict):
        raise SceneError(f"scene file {path}: a scene must be a mapping of keys to values, "
                         f"not a {type(raw).__name__}")
    return raw or {}


def load(path, overrides=()) -> dict:
    return validate(apply_overrides(read_scene(path), overrides))


CLOSE_PACKING = math.pi / (3.0 * math.sqrt(2.0))    # the densest packing of equal spheres (fcc, hcp): 0.7405
CLOSE_PACKED_LAYER = math.sqrt(2.0 / 3.0)          # spacing of close-packed (111) layers, in d


def densest_height(n, lx, lz):
    """The lowest free-surface height a bed of n spheres can have.

    Parameters
    ----------
    n : int
        Number of spheres (diameter d).
    lx, lz : float
        Periods of the box, in d.

    Returns
    -------
    float
        In d: the height of n spheres in close-packed layers on the lx x lz floor,
        1 - sqrt(2/3) + n (pi/6) / (lx lz CLOSE_PACKING) (the lowest layer's centres at
        1/2, the top one's tops 1/2 above its centres), and at least 1 d (one sphere on
        the floor)."""
    return max(1.0, 1.0 - CLOSE_PACKED_LAYER + n * (math.pi / 6.0) / (lx * lz * CLOSE_PACKING))


def _check_bulk_region(scene, n, box):
    """Refuse a scene whose bed cannot give a bulk nu: even packed as densely as spheres
    can be, its bulk region [y_lo, h - margin] would be thinner than MIN_REGION."""
    ob = scene["observe"]
    h = densest_height(n, box.lx, box.lz)
    top = h - ob["margin"]
    if top - ob["y_lo"] >= MIN_REGION:
        return
    need = ob["y_lo"] + ob["margin"] + MIN_REGION          # the height a bulk region needs, in d
    n_min = math.ceil((need - 1.0 + CLOSE_PACKED_LAYER) * box.lx * box.lz * CLOSE_PACKING / (math.pi / 6.0) - 1e-9)
    raise SceneError(
        f"n_particles: {n} spheres on a {box.lx:g} d x {box.lz:g} d floor cannot give a bulk solids fraction nu: "
        f"even in close-packed layers (nu = {CLOSE_PACKING:.4f}) they reach h = {h:.3g} d, and the "
        f"bulk region [observe.y_lo, h - observe.margin] = [{ob['y_lo']:g}, {top:.3g}] d must be at least "
        f"{MIN_REGION:g} d thick; give n_particles >= {n_min} for this box, or a smaller observe.margin or observe.y_lo")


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
    for key in ("tap", "from_sweep", "source"):
        if key in ini and ini["state"] != "file":
            raise SceneError(f"initial.{key}: only with initial.state 'file' (a bed read from a file)")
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
        given = [f"drive.{k}" for k in DRIVE_INTENSITY if k in drv]
        if len(given) != 1:
            raise SceneError("drive: give exactly one of drive.amplitude_over_d, drive.Gamma and drive.epsilon"
                             + (f" (over-determined: {' and '.join(given)})" if given else ""))
        if "epsilon" in drv and scene["gravity"] <= 0:
            raise SceneError(f"gravity: {scene['gravity']}: a drive given by drive.epsilon = 1 + (A omega)^2 / (2 g h) "
                             "needs gravity > 0 (give drive.amplitude_over_d instead)")
        if drv["mode"] == "vibration" and drv.get("duration") is None:
            raise SceneError("drive.duration: required for drive.mode 'vibration'")
        if "delta0" in scene["pour"]:
            raise SceneError("pour.delta0: MC only")
        if "Gamma" in drv and scene["gravity"] <= 0:
            raise SceneError(f"gravity: {scene['gravity']}: a drive given by drive.Gamma = a (2 pi f)^2 / g "
                             "needs gravity > 0 (give drive.amplitude_over_d instead)")
    _check_bulk_region(scene, n, box)


# --- the typed scene -------------------------------------------------------------
#
# A validated mapping becomes a `Scene` once, in `Scene.from_mapping`: one frozen
# record per section, named as the schema names it, holding the values exactly as
# the mapping has them (no conversion: the simulation is built from the same numbers).
# Everything below the command line reads these records; the mapping itself is kept
# read-only for what is written verbatim into a realization file's attributes.


_SECTIONS = {"box": Box, "initial": Initial, "observe": Observe, "tap": Tap, "settle": Settle, "pour": Pour,
             "material": Material, "drive": DriveSpec, "integrator": IntegratorSpec, "record": RecordSpec}
_NESTED = {(Observe, "profiles"): ProfileSchedule, (Initial, "source"): BedSource}


def _as_tuple(value):
    return tuple(_as_tuple(v) for v in value) if isinstance(value, list) else value


def _record(cls, value, key):
    """The frozen record `cls` of the section `value` (a mapping) at the dotted `key`."""
    if value is None:
        return None
    if not isinstance(value, dict):
        raise SceneError(f"{key}: a section must be a mapping, not {type(value).__name__}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(map(str, set(value) - names))
    if unknown:
        raise SceneError(f"{key}: unknown keys {unknown}")
    kwargs = {}
    for name, v in value.items():
        nested = _NESTED.get((cls, name))
        kwargs[name] = _record(nested, v, f"{key}.{name}") if nested else _as_tuple(v)
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise SceneError(f"{key}: {exc}") from None


@dataclass(frozen=True)
class Scene:
    """One realization's physics and outputs, typed: built once from a validated scene
    mapping (`Scene.from_mapping`, `Scene.load`), read by everything below the command
    line.  Two scenes compare equal when every parameter is equal; `mapping` is the
    validated mapping (a copy) for what is written verbatim into a file's attributes.
    Sections a model does not have are None (MC: no material, gravity, drive,
    integrator, record; DEM: no tap, settle)."""
    model: str
    n_particles: int
    box: Box
    taps: int = None
    seed: int = None
    initial: Initial = None
    observe: Observe = None
    pour: Pour = None
    tap: Tap = None
    settle: Settle = None
    material: Material = None
    gravity: float = None               # m s-2
    drive: DriveSpec = None
    integrator: IntegratorSpec = None
    record: RecordSpec = None
    _mapping: dict = field(default=None, compare=False, repr=False)

    @classmethod
    def from_mapping(cls, mapping):
        """The typed scene of a validated scene mapping (`validate`), or of the scene a
        realization file recorded.

        Parameters
        ----------
        mapping : dict
            A validated scene: every default filled in.

        Returns
        -------
        Scene
            Raises SceneError for a mapping that is not a scene (unknown keys, a
            section that is not a mapping)."""
        if not isinstance(mapping, dict):
            raise SceneError("a scene must be a mapping of keys to values")
        names = {f.name for f in fields(cls)} - {"_mapping"}
        unknown = sorted(map(str, set(mapping) - names))
        if unknown:
            raise SceneError(f"unknown keys {unknown}")
        kwargs = {k: (_record(_SECTIONS[k], v, k) if k in _SECTIONS else v) for k, v in mapping.items()}
        try:
            return cls(**kwargs, _mapping=copy.deepcopy(mapping))
        except TypeError as exc:
            raise SceneError(str(exc)) from None

    @classmethod
    def load(cls, path, overrides=()):
        """The typed scene of a scene file.

        Parameters
        ----------
        path : str or Path
            A scene YAML file.
        overrides : sequence of str
            `key.sub=value` strings applied before validation (`apply_overrides`).

        Returns
        -------
        Scene
            Raises SceneError naming the key of anything invalid."""
        return cls.from_mapping(load(path, overrides))

    @property
    def mapping(self) -> dict:
        """The validated scene mapping (a copy: the scene itself cannot be changed through it)."""
        return copy.deepcopy(self._mapping)

    def with_run(self, seed, taps):
        """This scene with the seed and the number of taps of a run.

        Parameters
        ----------
        seed : int
            The realization's seed.
        taps : int
            The last tap the run writes.

        Returns
        -------
        Scene"""
        m = self.mapping
        m["seed"], m["taps"] = seed, taps
        return Scene.from_mapping(m)

    def with_bed_source(self, source):
        """This scene with the provenance of the bed it starts from.

        Parameters
        ----------
        source : dict
            file, sha256, tap, model and conversion of the bed
            (analysis.config.build.initial_bed).

        Returns
        -------
        Scene
            With `initial.source`, appended to the `initial` section."""
        m = self.mapping
        return Scene.from_mapping({**m, "initial": {**m["initial"], "source": source}})

    def sections_differing(self, other):
        """The sections whose parameters differ from `other`'s, the run's seed and taps aside.

        Parameters
        ----------
        other : Scene

        Returns
        -------
        list of str
            The top-level scene keys, sorted; empty when a file of `other` may
            continue a realization of this scene."""
        return sorted(f.name for f in fields(self) if f.compare and f.name not in ("taps", "seed")
                      and getattr(self, f.name) != getattr(other, f.name))
