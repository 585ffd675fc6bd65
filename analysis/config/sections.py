"""The sections of a typed scene: one frozen record per section of the scene schema
(analysis/config/schemas/scene.schema.yaml), its fields named as the schema names the
keys.  A record holds the values as the validated scene gives them, unconverted; a
key a scene does not give is None.  `analysis.config.scene.Scene` is built from them.
"""
from dataclasses import dataclass

from analysis.store.profiles import ProfileSchedule     # observe.profiles: the rule itself


@dataclass(frozen=True)
class Observe:
    """observe: how a bed is measured (lengths in d)."""
    margin: float = None
    y_lo: float = None
    bin_width: float = None
    profile_top: object = None          # a length in d, or "auto"
    contact_cutoff: float = None
    snapshots: tuple = ()               # taps whose positions are kept
    profiles: ProfileSchedule = None


@dataclass(frozen=True)
class BedSource:
    """initial.source, recorded by the run: where a bed read from a file came from."""
    sweep: str = None
    file: str = None
    sha256: str = None
    tap: int = None
    model: str = None
    conversion: str = None
    conversion_passes: int = None
    conversion_largest_overlap: float = None    # d
    conversion_nu_change: float = None


@dataclass(frozen=True)
class Initial:
    """initial: the state tap 1 starts from."""
    state: str = None                   # poured, crystal or file
    fill_fraction: float = None
    settle: bool = None
    path: str = None                    # state file: the realization file of the bed
    tap: object = None                  # its tap (an integer or "last"; None: last)
    from_sweep: str = None
    source: BedSource = None


@dataclass(frozen=True)
class Tap:
    """MC tap: a lift by gamma d, or a dilation by lam (or matching a lift of match_gamma d)."""
    mode: str = None
    gamma: float = None
    lam: float = None
    match_gamma: float = None


@dataclass(frozen=True)
class Settle:
    """MC settle rule (lengths in d, beta in 1/(m g d), counts in steps)."""
    beta: float = None
    delta0: float = None
    delta_min: float = None
    adapt_interval: int = None
    adapt_factor: float = None
    adapt_acceptance: float = None
    check_interval: int = None
    check_interval_per_particle: float = None
    tolerance: float = None
    consecutive: int = None
    monitor: str = None
    height_tolerance: float = None
    max_steps: int = None
    max_steps_per_particle: float = None


@dataclass(frozen=True)
class Pour:
    """pour: MC delta0 (d); DEM ke_threshold (J) and max_time (s)."""
    delta0: float = None
    ke_threshold: float = None
    max_time: float = None


@dataclass(frozen=True)
class Material:
    """DEM material: diameter (m), density (kg m-3), restitution, friction, k1 (N m-1), k0_over_k1."""
    diameter: float = None
    density: float = None
    restitution: float = None
    friction: float = None
    k1: float = None
    k0_over_k1: float = None


@dataclass(frozen=True)
class DriveSpec:
    """DEM drive: a half-sine tap or a vibration of the floor (frequency in Hz, times in s)."""
    mode: str = None
    frequency: float = None
    amplitude_over_d: float = None
    Gamma: float = None
    epsilon: float = None
    duration: float = None
    relax_time: float = None
    relax_ke_threshold: float = None
    relax_max: float = None


@dataclass(frozen=True)
class IntegratorSpec:
    """DEM integrator: dt (s, or "auto"), skin and overlap_limit (d), check_interval (steps)."""
    dt: object = None
    steps_per_collision: float = None
    force_dt: bool = None
    skin: float = None
    overlap_limit: float = None
    energy_growth: float = None
    check_interval: int = None


@dataclass(frozen=True)
class RecordSpec:
    """DEM record: nu against time within a tap, every series_interval s."""
    nu_time_series: bool = None
    series_interval: float = None
