"""Typed parameter records of the DEM model and the choice of the time step.

All quantities in SI units except where a name says `_over_d` or the docstring
says "in d".  The records are frozen: a simulation is a pure function of them
and of the seed.
"""
import math
from dataclasses import dataclass, field
from typing import Optional

# Defaults (documented in docs/MODELS.md, section DEM).  A scene's defaults are those of
# analysis/config/schemas/scene.schema.yaml; tests/test_layout.py checks that they agree with these.
STANDARD_GRAVITY = 9.81              # m/s^2
DEFAULT_STEPS_PER_COLLISION = 25.0   # dt = t_c / n
DEFAULT_SKIN = 0.1                   # neighbour-list skin, in d (a settled bed lists 4.1 partners per sphere,
                                     # 2.7 touching; 0.2 lists 4.8, which the force loop visits)
DEFAULT_OVERLAP_LIMIT = 0.05         # overlap / d beyond which a run is declared unstable
DEFAULT_ENERGY_GROWTH = 0.01         # allowed growth of the undriven mechanical energy, in N m g d
DEFAULT_CHECK_INTERVAL = 250         # steps between the checks done outside the kernel
DEFAULT_POUR_KE = 1.0e-8             # J per particle (~1e-5 m g d for the reference sphere): a poured bed is settled below it
DEFAULT_POUR_MAX_TIME = 10.0         # s (a frictionless e = 0.9 pour of 3456 spheres needs ~5 s)
MAX_COORDINATION = 12                # the most contacts a sphere of a monodisperse bed can have


class DEMTimestepError(ValueError):
    """A time step above the stable bound was asked for without force_dt."""


@dataclass(frozen=True)
class Material:
    diameter: float = 0.02        # m
    density: float = 1200.0       # kg/m^3
    restitution: float = 0.9      # e = sqrt(K1/K2)
    friction: float = 0.1         # mu
    k1: float = 1.0e6             # N/m, loading stiffness: max overlap 0.39 % d in the Gamma = 2 reference tap
    k0_over_k1: float = 0.8       # initial tangential stiffness K0 / K1

    def __post_init__(self):
        for name in ("diameter", "density", "k1", "k0_over_k1"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"material.{name} must be positive, got {getattr(self, name)}")
        if not 0.0 < self.restitution <= 1.0:
            raise ValueError(f"material.restitution must be in (0, 1], got {self.restitution}")
        if not self.friction >= 0.0:
            raise ValueError(f"material.friction must be >= 0, got {self.friction}")

    @property
    def mass(self) -> float:
        return self.density * math.pi * self.diameter ** 3 / 6.0

    @property
    def inertia(self) -> float:
        """Moment of inertia of a solid sphere, m d^2 / 10."""
        return self.mass * self.diameter ** 2 / 10.0

    @property
    def k2(self) -> float:
        return self.k1 / self.restitution ** 2

    @property
    def k0(self) -> float:
        return self.k0_over_k1 * self.k1

    @property
    def frictional(self) -> bool:
        return self.friction > 0.0


@dataclass(frozen=True)
class Integrator:
    dt: Optional[float] = None                        # s; None = automatic
    steps_per_collision: float = DEFAULT_STEPS_PER_COLLISION
    force_dt: bool = False
    skin: float = DEFAULT_SKIN                        # in d
    overlap_limit: float = DEFAULT_OVERLAP_LIMIT      # in d
    energy_growth: float = DEFAULT_ENERGY_GROWTH      # in N m g d
    check_interval: int = DEFAULT_CHECK_INTERVAL      # steps

    def __post_init__(self):
        if self.dt is not None and not self.dt > 0.0:
            raise ValueError(f"integrator.dt must be positive, got {self.dt}")
        if not self.steps_per_collision >= 1.0:
            raise ValueError(f"integrator.steps_per_collision must be >= 1, got {self.steps_per_collision}")
        if not 0.0 < self.skin <= 0.5:
            raise ValueError(f"integrator.skin must be in (0, 0.5] d, got {self.skin}")
        if not 0.0 < self.overlap_limit < 0.5:
            raise ValueError(f"integrator.overlap_limit must be in (0, 0.5) d, got {self.overlap_limit}")
        if self.check_interval < 1:
            raise ValueError("integrator.check_interval must be >= 1")


@dataclass(frozen=True)
class Drive:
    """Floor motion of every tap: y_floor = A sin(omega t) for 0 <= t <= t_motion, then 0,
    omega = 2 pi f.

    A tap is one half-sine pulse: its duration tau and its frequency are one quantity,
    tau = 1/(2f), omega = pi/tau (a scene may give either; analysis.config.scene
    derives the other).  The intensity measures of a pulse (docs/MODELS.md, "Tap
    intensity"): Gamma = A omega^2 / g (its peak acceleration over g), A/d, and
    epsilon = 1 + (A omega)^2 / (2 g h) (Gago, Maza & Pugnaloni 2015), h the bed height.
    The amplitude is given (`amplitude`, m), or, with `epsilon`, found at run time from
    the height of the bed before the first tap (`amplitude_from_epsilon`) and then kept
    for every tap."""
    mode: str = "tap"                        # tap: one half-sine; vibration: for `duration`
    frequency: float = 7.5                   # Hz
    amplitude: Optional[float] = 0.4413 * 0.02   # m; None when given by epsilon
    duration: Optional[float] = None         # s, vibration only
    relax_time: float = 0.5                  # s, fixed relaxation after the motion ...
    relax_ke_threshold: Optional[float] = None   # ... or end early below this KE per particle (J)
    relax_max: float = 2.0                   # s, cap of an early-ending relaxation
    epsilon: Optional[float] = None          # 1 + (A omega)^2 / (2 g h): the amplitude follows from h at tap 1

    def __post_init__(self):
        if self.mode not in ("tap", "vibration"):
            raise ValueError(f"drive.mode must be 'tap' or 'vibration', got {self.mode!r}")
        if not self.frequency > 0.0:
            raise ValueError(f"drive.frequency must be positive, got {self.frequency}")
        if (self.amplitude is None) == (self.epsilon is None):
            raise ValueError("drive: give the amplitude or epsilon, exactly one")
        if self.amplitude is not None and not self.amplitude >= 0.0:
            raise ValueError(f"drive amplitude must be >= 0, got {self.amplitude}")
        if self.epsilon is not None and not self.epsilon >= 1.0:
            raise ValueError(f"drive.epsilon must be >= 1, got {self.epsilon}")
        if self.mode == "vibration" and not (self.duration and self.duration > 0.0):
            raise ValueError("drive.duration: required (> 0) for drive.mode 'vibration'")
        if self.relax_time < 0.0 or self.relax_max < 0.0:
            raise ValueError("drive.relax_time and drive.relax_max must be >= 0")

    @property
    def omega(self) -> float:
        """Angular frequency of the floor motion, 2 pi f (a tap: pi / tau)."""
        return 2.0 * math.pi * self.frequency

    @staticmethod
    def amplitude_from_gamma(gamma: float, frequency: float, g: float) -> float:
        """a = Gamma g / (2 pi f)^2."""
        return gamma * g / (2.0 * math.pi * frequency) ** 2

    @staticmethod
    def amplitude_from_epsilon(epsilon: float, frequency: float, g: float, height: float) -> float:
        """A = sqrt(2 g h (epsilon - 1)) / omega, omega = 2 pi f, h the bed height (m):
        the inverse of epsilon = 1 + (A omega)^2 / (2 g h)."""
        return math.sqrt(2.0 * g * height * (epsilon - 1.0)) / (2.0 * math.pi * frequency)

    @staticmethod
    def epsilon_of(amplitude: float, frequency: float, g: float, height: float) -> float:
        """epsilon = 1 + (A omega)^2 / (2 g h) (Gago, Maza & Pugnaloni, PRE 91, 032207, 2015)."""
        if not (g > 0.0 and height > 0.0):
            return math.inf if amplitude > 0.0 else 1.0
        return 1.0 + (amplitude * 2.0 * math.pi * frequency) ** 2 / (2.0 * g * height)

    def gamma(self, g: float, amplitude: Optional[float] = None) -> float:
        """Gamma = a (2 pi f)^2 / g (of `amplitude` when given, else the drive's own)."""
        a = self.amplitude if amplitude is None else amplitude
        return a * (2.0 * math.pi * self.frequency) ** 2 / g if g > 0 else math.inf

    @property
    def motion_time(self) -> float:
        """Length of the floor motion.  A tap lasts half a period, tau = 1/(2f); a
        vibration is rounded up to whole half-periods, so the floor ends where it started
        (y = 0) and never jumps."""
        half = 0.5 / self.frequency
        if self.mode == "tap":
            return half
        return math.ceil(self.duration / half - 1e-9) * half


@dataclass(frozen=True)
class Pour:
    fill_fraction: float = 0.3               # solids fraction of the tall region
    ke_threshold: float = DEFAULT_POUR_KE    # J per particle
    max_time: float = DEFAULT_POUR_MAX_TIME  # s; a pour not settled by then fails


@dataclass(frozen=True)
class Record:
    nu_time_series: bool = False
    series_interval: float = 0.01            # s


@dataclass(frozen=True)
class DEMParams:
    n: int
    lx: float                                # in d
    lz: float                                # in d
    material: Material = field(default_factory=Material)
    gravity: float = STANDARD_GRAVITY
    integrator: Integrator = field(default_factory=Integrator)
    drive: Drive = field(default_factory=Drive)
    pour: Pour = field(default_factory=Pour)
    record: Record = field(default_factory=Record)
    initial: str = "poured"                  # poured | crystal | given
    settle_initial: bool = True              # settle a crystal / given state before tap 1

    def __post_init__(self):
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")
        smallest = 2.0 * (1.0 + self.integrator.skin)
        if self.lx < smallest or self.lz < smallest:
            raise ValueError(f"box {self.lx} x {self.lz} d is too narrow: the DEM neighbour search "
                             f"needs lx, lz >= 2 (1 + skin) = {smallest} d")
        if self.initial not in ("poured", "crystal", "given"):
            raise ValueError(f"initial must be poured, crystal or given, got {self.initial!r}")
        if self.gravity < 0.0:
            raise ValueError("gravity must be >= 0")


# --- time step -------------------------------------------------------------

def collision_time(material: Material, reduced_mass: float) -> float:
    """Duration of a binary Walton-Braun collision of reduced mass m*:
    a quarter period of loading on K1 plus a quarter period of unloading on K2,
    t_c = (pi/2) (sqrt(m*/K1) + sqrt(m*/K2)) = (pi/2) sqrt(m*/K1) (1 + e)."""
    return 0.5 * math.pi * (math.sqrt(reduced_mass / material.k1) + math.sqrt(reduced_mass / material.k2))


def shortest_collision_time(material: Material) -> float:
    """The stiffest binary contact: sphere-sphere (m* = m/2); sphere-floor (m* = m) is longer."""
    m = material.mass
    return min(collision_time(material, 0.5 * m), collision_time(material, m))


def highest_contact_frequency(material: Material) -> float:
    """Largest angular frequency of one contact: normal unloading sqrt(K2/m*) with
    m* = m/2 (sphere-sphere), and with friction the tangential spring K0 acting on
    the tangential reduced mass of two spheres that also roll, m/7
    (1/m_t = 2 (1/m + (d/2)^2 / I) = 7/m)."""
    m = material.mass
    w = math.sqrt(material.k2 / (0.5 * m))
    if material.frictional:
        w = max(w, math.sqrt(material.k0 * 7.0 / m))
    return w


def stable_dt_bound(material: Material) -> float:
    """Largest dt accepted without force_dt: the velocity-Verlet bound 2/omega of the
    stiffest contact, divided by sqrt(12) because a sphere with its 12 possible
    contacts has modes up to sqrt(12) times stiffer than a single contact."""
    return 2.0 / (highest_contact_frequency(material) * math.sqrt(MAX_COORDINATION))


def choose_dt(material: Material, integrator: Integrator) -> float:
    """dt = t_c / n (automatic), but never above half the stable bound: for e -> 0 the
    unloading spring K2 = K1/e^2 is far stiffer than the loading one that sets t_c, and
    it is K2 that the integrator must resolve (e = 0.9: t_c/25 is already below, so n
    decides; e = 0.05: dt = t_c/114).  A user's dt is taken if it is within the stable
    bound (or force_dt is set)."""
    t_c = shortest_collision_time(material)
    bound = stable_dt_bound(material)
    if integrator.dt is None:
        return min(t_c / integrator.steps_per_collision, 0.5 * bound)
    if integrator.dt > bound and not integrator.force_dt:
        raise DEMTimestepError(
            f"integrator.dt = {integrator.dt:.4g} s is above the stable bound {bound:.4g} s "
            f"(t_c = {t_c:.4g} s, bound = t_c/{t_c / bound:.3g}; automatic dt = t_c/"
            f"{DEFAULT_STEPS_PER_COLLISION:g} = {t_c / DEFAULT_STEPS_PER_COLLISION:.4g} s); "
            "lower it, or set integrator.force_dt: true to run anyway")
    return integrator.dt
