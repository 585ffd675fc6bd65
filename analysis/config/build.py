"""Scene -> simulation: where a typed scene becomes simcore's parameter records.

`build_simulation(scene)` returns an `MCSimulation` or a `DEMSimulation`, both of
which follow `simcore.Simulation`.  The scene is an `analysis.config.scene.Scene`
(a validated mapping is accepted too and typed once, on entry); validation filled
in every default from the schema (analysis/config/schemas/scene.schema.yaml), so
this module states no default of its own.

DEM: the box lengths are in units of d, everything else in SI.  The drive gives
exactly one of `amplitude_over_d`, `Gamma` and `epsilon`; the others follow from
Gamma = A (2 pi f)^2 / g and epsilon = 1 + (A 2 pi f)^2 / (2 g h) (docs/MODELS.md,
"Tap intensity").
"""
import math

import numpy as np

from simcore import mc
from simcore.dem import DEMParams, DEMSimulation, Drive, Integrator, Material, Pour, Record
from simcore.observables import ObservationParams

from analysis.config.scene import Scene, SceneError

REFERENCE_N = 3456
REFERENCE_CHECK_INTERVAL = 1_000_000     # steps, for N = 3456 (about 289 per particle)
DEFAULT_MAX_STEPS_PER_PARTICLE = 50_000  # the schema's "default 50000 per particle" (it depends on N)


def as_scene(scene) -> Scene:
    """A scene as a typed Scene.

    Parameters
    ----------
    scene : Scene or dict
        A Scene, or a validated scene mapping (analysis.config.scene.validate).

    Returns
    -------
    Scene
        `scene` itself, or the Scene of the mapping."""
    return scene if isinstance(scene, Scene) else Scene.from_mapping(scene)


# --- both models ---------------------------------------------------------------

def profile_top(scene):
    """The top of the profiles, in d: observe.profile_top, or for "auto" the height of
    the bed at solids fraction 0.45 plus 4 d.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    float
        Height above the floor, in d."""
    scene = as_scene(scene)
    top = scene.observe.profile_top
    if top == "auto":
        area = scene.box.lx * scene.box.lz
        top = math.ceil(scene.n_particles * math.pi / 6 / (area * 0.45) + 4.0)
    return float(top)


def observation_params(scene):
    """How the scene's bed is measured.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    simcore.observables.ObservationParams
        Lengths in d."""
    scene = as_scene(scene)
    ob = scene.observe
    return ObservationParams(lx=float(scene.box.lx), lz=float(scene.box.lz),
                             margin=ob.margin, y_lo=ob.y_lo, bin_width=ob.bin_width,
                             profile_top=profile_top(scene), contact_cutoff=ob.contact_cutoff)


def _read_bed(path, n, tap="last"):
    """(positions in d at `tap`, the file's dataset attributes, the tap read)."""
    from pathlib import Path
    from analysis.store.reading import TapNotRecorded, read_bed
    if Path(path).exists() and not Path(path).is_file():
        raise SceneError(f"initial.path: {path} is not a regular file (a directory or device)")
    try:
        bed = read_bed(path, tap)
    except FileNotFoundError:
        raise SceneError(f"initial.path: file not found: {path}") from None
    except KeyError:
        raise SceneError(f"initial.path: {path} has no 'position' variable") from None
    except TapNotRecorded as exc:
        raise SceneError(f"initial.tap: {path} holds no positions of tap {exc.tap}; the taps it recorded "
                         f"are {exc.recorded} (observe.snapshots lists the taps a run keeps)") from None
    except (OSError, ValueError, RuntimeError) as exc:     # truncated, not netCDF, a directory
        raise SceneError(f"initial.path: {path} is not a readable realization file ({type(exc).__name__}: "
                         f"{str(exc)[:200]})") from None
    pos, attrs = bed.positions, bed.attrs
    problem = _count_problem(pos, n)
    if problem:
        raise SceneError(f"initial.path: {path} {problem}")
    problem = _recorded_data_problem(path)
    if problem:
        raise SceneError(f"initial.path: {path} {problem}")
    if attrs.get("status") == "failed":
        raise SceneError(f"initial.path: {path} holds a failed run ({attrs.get('reason', 'no reason recorded')})")
    return pos, attrs, bed.tap


def initial_bed(scene):
    """The bed a scene with initial.state = file starts from, and where it came from.

    The bed is the one the source file recorded at `initial.tap` (default: its last tap).
    Across models (docs/MODELS.md, "Beds across models"): positions are stored in d by
    both models, with y above the floor, so an MC bed becomes a DEM bed by the DEM's own
    scaling by the diameter, at rest (zero velocities, no contact history).  A DEM bed
    carries contact overlaps of about 1e-4..1e-3 d, which a hard-sphere start refuses: for
    an MC scene it is made admissible by `simcore.packings.push_apart` (every overlapping
    pair pushed apart along its line of centres, both spheres by half the gap, until none
    is left; spheres below the floor lifted onto it).

    Parameters
    ----------
    scene : Scene
        A scene whose initial.state is "file".

    Returns
    -------
    positions : numpy.ndarray, shape (n_particles, 3)
        Sphere centres in d, y above the floor.
    source : dict
        Which file (and its SHA-256), which tap, the source model and what the
        conversion did, including its change of the bulk solids fraction nu (by the
        consuming scene's observation rule)."""
    import yaml
    from analysis.store import reading
    from analysis.store.catalog import sha256
    from simcore.observables import observe
    from simcore.packings import push_apart
    scene = as_scene(scene)
    ini = scene.initial
    path, n = ini.path, scene.n_particles
    pos, attrs, tap = _read_bed(path, n, "last" if ini.tap is None else ini.tap)
    try:
        source_scene = reading.recorded_scene(attrs)
    except yaml.YAMLError:
        source_scene = {}
    model = str(attrs.get("model", source_scene.get("model", "unknown")))
    box = source_scene.get("box") or {}
    lx, lz = float(scene.box.lx), float(scene.box.lz)
    if box and (float(box.get("lx", lx)) != lx or float(box.get("lz", lz)) != lz):
        raise SceneError(f"initial.path: {path} is a bed on a {box.get('lx')} d x {box.get('lz')} d floor, "
                         f"this scene's box is {lx} d x {lz} d")
    problem = _finite_problem(pos)
    if problem:
        raise SceneError(f"initial.path: {path} {problem}")
    source = {"file": str(path), "sha256": sha256(path), "tap": int(tap), "model": model,
              "conversion": "none"}
    if ini.from_sweep:
        source = {"sweep": ini.from_sweep, **source}
    if scene.model == "mc" and model == "dem":
        obs = observation_params(scene)
        before = observe(pos, obs, 0.0)["nu"]
        try:
            pos, passes, largest = push_apart(pos, lx, lz)
        except ValueError as exc:
            raise SceneError(f"initial.path: the DEM bed in {path} cannot be made a hard-sphere bed ({exc})") from None
        after = observe(pos, obs, 0.0)["nu"]
        source.update(conversion="push_apart", conversion_passes=int(passes),
                      conversion_largest_overlap=float(largest), conversion_nu_change=float(after - before))
    return pos, source


def bed_provenance(scene):
    """The scene with `initial.source` filled in (what initial_bed reports) when it
    starts from a file, and the bed's positions.

    The source is recorded in the realization file's attributes and the catalog's
    parameters; the positions can be handed to build_simulation, so that the file is
    read, hashed and converted once.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    scene : Scene
        With initial.source when it starts from a file, else `scene` itself.
    bed : numpy.ndarray, shape (n_particles, 3), or None
        Sphere centres in d; None when the scene does not start from a file."""
    scene = as_scene(scene)
    if scene.initial.state != "file":
        return scene, None
    bed, source = initial_bed(scene)
    return scene.with_bed_source(source), bed


def build_simulation(scene, bed=None):
    """The simcore simulation of a scene.

    Parameters
    ----------
    scene : Scene
    bed : numpy.ndarray, shape (n_particles, 3), optional
        The positions (in d) initial_bed gives for it; read from the scene's file when
        None and the scene starts from one.

    Returns
    -------
    simcore.Simulation
        An MCSimulation or a DEMSimulation."""
    scene = as_scene(scene)
    return build_mc(scene, bed) if scene.model == "mc" else build_dem(scene, bed)


# --- MC ------------------------------------------------------------------------

def settle_counts(scene):
    """The settle rule's counts, resolving the per-particle forms.

    Parameters
    ----------
    scene : Scene
        An MC scene.

    Returns
    -------
    check_interval, max_steps : int
        In MC steps (trial moves)."""
    scene = as_scene(scene)
    n = scene.n_particles
    st = scene.settle
    if st.check_interval is not None:
        check = st.check_interval
    elif st.check_interval_per_particle is not None:
        check = st.check_interval_per_particle * n
    else:
        check = REFERENCE_CHECK_INTERVAL * n / REFERENCE_N
    if st.max_steps is not None:
        budget = st.max_steps
    else:
        per = st.max_steps_per_particle
        budget = (DEFAULT_MAX_STEPS_PER_PARTICLE if per is None else per) * n
    return max(1, int(round(check))), max(1, int(round(budget)))


def settle_params(scene) -> mc.SettleParams:
    """The settle rule of an MC scene, per-particle counts resolved.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    simcore.mc.SettleParams
        Lengths in d, beta in 1/(m g d), counts in steps."""
    scene = as_scene(scene)
    check, budget = settle_counts(scene)
    st = scene.settle
    try:
        return mc.SettleParams(beta=st.beta, delta0=st.delta0, delta_min=st.delta_min,
                               adapt_interval=st.adapt_interval, adapt_factor=st.adapt_factor,
                               adapt_acceptance=st.adapt_acceptance, check_interval=check,
                               tolerance=st.tolerance, consecutive=st.consecutive, max_steps=budget,
                               monitor=st.monitor, height_tolerance=st.height_tolerance)
    except ValueError as exc:
        raise SceneError(f"settle: {exc}") from None


def build_mc(scene, bed=None) -> mc.MCSimulation:
    """The MC simulation of a scene.

    Parameters
    ----------
    scene : Scene
        An MC scene.
    bed : numpy.ndarray, shape (n_particles, 3), optional
        As for build_simulation (positions in d).

    Returns
    -------
    simcore.mc.MCSimulation"""
    scene = as_scene(scene)
    settle = settle_params(scene)
    tap = scene.tap
    ini = scene.initial
    positions = None
    if ini.state == "file":
        positions = initial_bed(scene)[0] if bed is None else bed
        problem = _hard_sphere_problem(positions, scene) or _settle_reach_problem(positions, scene)
        if problem:
            raise SceneError(f"initial.path: {ini.path} {problem}")
    return mc.MCSimulation(
        n=scene.n_particles, obs=observation_params(scene), settle=settle,
        tap=mc.TapParams(mode=tap.mode, gamma=tap.gamma, lam=tap.lam, match_gamma=tap.match_gamma),
        initial=mc.InitialParams(state=ini.state, fill_fraction=ini.fill_fraction,
                                 pour_delta0=scene.pour.delta0, settle=ini.settle,
                                 positions=positions))


# --- DEM -----------------------------------------------------------------------

def _material(m):
    return Material(diameter=float(m.diameter), density=float(m.density),
                    restitution=float(m.restitution), friction=float(m.friction),
                    k1=float(m.k1), k0_over_k1=float(m.k0_over_k1))


def _drive(dr, diameter, g):
    """The Drive of a drive section: A from amplitude_over_d or Gamma here, or
    (epsilon) at run time from the bed before the first tap.  A tap's duration is
    already in its frequency (f = 1/(2 duration), analysis.config.scene)."""
    f = float(dr.frequency)
    eps = None
    if dr.amplitude_over_d is not None:
        a = float(dr.amplitude_over_d) * diameter
    elif dr.Gamma is not None:
        a = Drive.amplitude_from_gamma(float(dr.Gamma), f, g)
    else:
        a, eps = None, float(dr.epsilon)
    thr = dr.relax_ke_threshold
    return Drive(mode=dr.mode, frequency=f, amplitude=a, duration=dr.duration,
                 relax_time=float(dr.relax_time),
                 relax_ke_threshold=None if thr is None else float(thr),
                 relax_max=float(dr.relax_max), epsilon=eps)


def _integrator(ig):
    dt = ig.dt
    return Integrator(dt=None if dt == "auto" else float(dt),
                      steps_per_collision=float(ig.steps_per_collision),
                      force_dt=bool(ig.force_dt), skin=float(ig.skin),
                      overlap_limit=float(ig.overlap_limit), energy_growth=float(ig.energy_growth),
                      check_interval=int(ig.check_interval))


def dem_params(scene) -> DEMParams:
    """The DEM parameters of a scene.

    Parameters
    ----------
    scene : Scene
        A DEM scene.

    Returns
    -------
    simcore.dem.DEMParams
        Box lengths in d, everything else in SI units."""
    scene = as_scene(scene)
    mat = _material(scene.material)
    g = float(scene.gravity)
    ini, pour, rec = scene.initial, scene.pour, scene.record
    state = ini.state
    return DEMParams(
        n=int(scene.n_particles), lx=float(scene.box.lx), lz=float(scene.box.lz),
        material=mat, gravity=g, integrator=_integrator(scene.integrator),
        drive=_drive(scene.drive, mat.diameter, g),
        pour=Pour(fill_fraction=float(ini.fill_fraction), ke_threshold=float(pour.ke_threshold),
                  max_time=float(pour.max_time)),
        record=Record(nu_time_series=bool(rec.nu_time_series), series_interval=float(rec.series_interval)),
        initial="given" if state == "file" else state,
        settle_initial=bool(ini.settle) if state == "file" else True)


def build_dem(scene, bed=None) -> DEMSimulation:
    """The DEM simulation of a scene.  The seed enters only through the random streams
    the realization passes to prepare() (the pour placement).

    Parameters
    ----------
    scene : Scene
        A DEM scene.
    bed : numpy.ndarray, shape (n_particles, 3), optional
        As for build_simulation (positions in d).

    Returns
    -------
    simcore.dem.DEMSimulation"""
    scene = as_scene(scene)
    params = dem_params(scene)
    positions = None
    if params.initial == "given":
        positions = initial_bed(scene)[0] if bed is None else bed
        problem = _floor_problem(positions, scene)
        if problem:
            raise SceneError(f"initial.path: {scene.initial.path} {problem}")
    return DEMSimulation(params, positions_in_d=positions, observation=observation_params(scene))


# --- the checks of a bed and of a saved state --------------------------------
# Each gives the reason, worded to follow the file's name, or None.

def _count_problem(pos, n):
    if pos.ndim != 2 or pos.shape != (n, 3):
        count = pos.shape[0] if pos.ndim == 2 and pos.shape[1:] == (3,) else f"an array of shape {pos.shape}, not"
        return f"holds {count} spheres, the scene asks for {n}"
    return None


def _finite_problem(pos):
    if not np.all(np.isfinite(pos)):
        return "holds positions that are not finite numbers"
    return None


def _wrapped(pos, scene):
    """A copy of the centres (in d) with x and z mapped into the box."""
    from simcore.box import wrap_lateral
    pos = np.array(pos, dtype=np.float64, copy=True)
    wrap_lateral(pos, float(scene.box.lx), float(scene.box.lz))
    return pos


def _hard_sphere_problem(pos, scene):
    dmin, ymin = mc.overlap_report(_wrapped(pos, scene), scene.box.lx, scene.box.lz)
    if dmin < 1.0 - 1e-9 or ymin < 0.5 - 1e-9:
        return (f"has overlapping spheres (closest centres {dmin:.6f} d, lowest centre {ymin:.6f} d; "
                "hard spheres need >= 1 d and >= 0.5 d)")
    return None


def _floor_problem(pos, scene):
    """DEM: a centre lower than the deepest floor contact the integrator accepts."""
    lowest = float(np.min(pos[:, 1])) if len(pos) else 0.5
    limit = 0.5 - float(scene.integrator.overlap_limit)
    if lowest < limit:
        return (f"has a sphere below the floor (lowest centre {lowest:.6g} d; a DEM sphere on the floor has its "
                f"centre at >= 0.5 - integrator.overlap_limit = {limit:g} d)")
    return None


def _settle_reach_problem(pos, scene):
    """MC: a sphere so high that no settle could bring it down to the bed: a settle moves a
    sphere by at most settle.delta0 a trial move, and gives each about max_steps / N moves."""
    from analysis.config.scene import densest_height
    n = scene.n_particles
    _, budget = settle_counts(scene)
    reach = budget / n * float(scene.settle.delta0)
    bed = densest_height(n, float(scene.box.lx), float(scene.box.lz))
    top = float(np.max(pos[:, 1])) if len(pos) else 0.0
    if top - bed > reach:
        return (f"has a sphere at y = {top:.6g} d, {top - bed:.6g} d above the top of a packed bed of {n} spheres: "
                f"farther than a settle can move it ({budget / n:.6g} trial moves a sphere, each at most "
                f"settle.delta0 = {float(scene.settle.delta0):g} d, reach {reach:.6g} d), so every settle would "
                "stop at its budget")
    return None


def _recorded_data_problem(path):
    """A realization file whose data differ from the checksum it recorded."""
    from analysis.store.reading import read_dataset
    from analysis.store.realization import checksum_problem
    try:
        return checksum_problem(read_dataset(path))
    except (OSError, ValueError, RuntimeError):       # read as a bed already: not a realization file
        return None


def bed_problem(positions, scene):
    """Why sphere centres cannot be a bed of a scene, or None: the checks of a bed read
    from a file (`initial_bed`, `build_simulation`).

    Parameters
    ----------
    positions : array_like, shape (n_particles, 3)
        Sphere centres in d, y above the floor; x and z are taken modulo the box.
    scene : Scene

    Returns
    -------
    str or None
        The reason, worded to follow a file's name: not the scene's N, not finite,
        for MC overlapping or below the floor (hard spheres: centres >= 1 d apart and
        >= 0.5 d above the floor) or out of a settle's reach above the bed, for DEM
        deeper in the floor than the integrator's overlap limit."""
    scene = as_scene(scene)
    pos = np.asarray(positions, dtype=np.float64)
    problem = _count_problem(pos, scene.n_particles) or _finite_problem(pos)
    if problem:
        return problem
    if scene.model == "mc":
        return _hard_sphere_problem(pos, scene) or _settle_reach_problem(pos, scene)
    return _floor_problem(pos, scene)


def state_problem(state, scene, sim=None):
    """Why a saved model state (a file's checkpoint) cannot be continued by a scene's
    simulation, or None: its variables, shapes and finite values, and its positions
    checked as a bed (`bed_problem`).

    Parameters
    ----------
    state : dict
        {name: array}: the `checkpoint__<name>` variables of a realization file or part
        (analysis.store.realization.state_of).
    scene : Scene
    sim : simcore.Simulation, optional
        The scene's simulation as built, not yet prepared or restored (DEM: it gives
        the shapes of the state's arrays); None: built here, without reading a bed.

    Returns
    -------
    str or None
        The reason, worded to follow the file's name."""
    scene = as_scene(scene)
    n = scene.n_particles
    if scene.model == "mc":
        expected = {"position": (n, 3)}
        if scene.tap.mode == "dilation":
            expected["mc_lambda"] = ()
    else:
        if sim is None:
            sim = DEMSimulation(dem_params(scene), observation=observation_params(scene))
        expected = {name: np.shape(value) for name, value in sim.checkpoint().items()}
        if "dem_amplitude" in state:
            expected["dem_amplitude"] = ()
    for name, shape in expected.items():
        var = f"checkpoint__{name}"
        if name not in state:
            return f"lacks the checkpoint variable {var} (the saved state is incomplete)"
        value = np.asarray(state[name])
        if value.shape != shape:
            return f"has a checkpoint variable {var} of shape {value.shape}, this scene's state has {shape}"
        if value.dtype.kind not in "fiub":
            return f"has a checkpoint variable {var} that does not hold numbers"
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            return f"has a checkpoint variable {var} holding values that are not finite numbers"
    if scene.model == "mc":
        positions = state["position"]
    else:
        label = np.asarray(state["dem_label"])
        if not np.array_equal(np.sort(label), np.arange(n)):
            return f"has a checkpoint variable checkpoint__dem_label that is not a numbering of the {n} spheres"
        positions = np.asarray(state["dem_pos"]) / float(scene.material.diameter)
    problem = bed_problem(positions, scene)
    return f"has a checkpoint whose positions are no bed of this scene: it {problem}" if problem else None
