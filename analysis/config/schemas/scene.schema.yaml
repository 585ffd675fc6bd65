$schema: "https://json-schema.org/draft/2020-12/schema"
title: taprelax scene
description: >
  One realization's physics and outputs.  Lengths of the box, the observation
  region and the profiles are in units of the sphere diameter d; MC works in
  d and m g d throughout; DEM material and drive parameters are in SI units.
  Every number names its `units` (UDUNITS, or "d", "(m g d)^-1" as
  analysis/store/cf.py encodes them): a swept coordinate of an ensemble takes them.
type: object
additionalProperties: false
required: [model, n_particles]
properties:
  model: {enum: [mc, dem], description: "hard-sphere Monte Carlo or discrete element dynamics"}
  n_particles: {units: "1", type: integer, minimum: 1, maximum: 10000000, description: "at most 10^7 (memory: about 1 kB per sphere for MC, 8 kB for DEM)"}
  box:
    type: object
    additionalProperties: false
    default: {}
    properties:
      lx: {units: "d", type: number, minimum: 2, maximum: 10000, default: 12.0, description: "lateral period in x, in d"}
      lz: {units: "d", type: number, minimum: 2, maximum: 10000, default: 12.0, description: "lateral period in z, in d"}
  taps: {type: integer, minimum: 0, maximum: 100000000, default: 10}
  seed: {type: integer, minimum: 0, maximum: 9223372036854775807, default: 0, description: "at most 2^63 - 1 (a netCDF int64 attribute)"}
  initial:
    type: object
    additionalProperties: false
    default: {}
    properties:
      state: {enum: [poured, crystal, file], default: poured}
      fill_fraction: {units: "1", type: number, exclusiveMinimum: 0, maximum: 0.35, default: 0.3,
                      description: "solids fraction of the tall region the pour starts from"}
      path: {type: string, description: "realization file whose bed starts this one (state: file)"}
      file: {type: string, description: "shorthand: initial: {file: PATH} is initial: {state: file, path: PATH}"}
      tap: {anyOf: [{type: integer, minimum: 0, maximum: 100000000}, {const: last}],
            description: "state file: the tap whose bed is taken (a snapshot the file recorded, or its last tap; default last)"}
      from_sweep: {type: string, description: "set by the workflow (sweep initial.from_sweep): the sweep the bed comes from"}
      source: {type: object, description: "recorded by the run, not given: file, sha256, tap, model and conversion of the bed"}
      settle: {type: boolean, default: false, description: "settle a loaded state before tap 1"}
  observe:
    type: object
    additionalProperties: false
    default: {}
    properties:
      margin: {units: "d", type: number, minimum: 0, maximum: 100000, default: 2.0, description: "bulk region ends this far below the free surface, in d"}
      y_lo: {units: "d", type: number, minimum: 0, maximum: 100000, default: 0.0, description: "bulk region starts this far above the floor, in d"}
      bin_width: {units: "d", type: number, minimum: 1.0e-3, maximum: 1000, default: 0.05, description: "profile bin width, in d"}
      profile_top: {units: "d", anyOf: [{type: number, exclusiveMinimum: 0, maximum: 1.0e+6}, {const: auto}], default: auto,
                    description: "profiles cover [0, profile_top] above the floor, in d; auto = height of the bed at solids fraction 0.45 plus 4 d"}
      contact_cutoff: {units: "d", type: number, minimum: 1, maximum: 2, default: 1.05, description: "contact distance, in d"}
      snapshots: {type: array, maxItems: 100000, items: {type: integer, minimum: 0, maximum: 100000000}, default: [],
                  description: "taps whose positions are stored (the final positions always are)"}
      profiles:
        type: object
        additionalProperties: false
        default: {}
        description: >
          taps whose profiles nu(y), n_bar(y) and contact distributions are kept (per-tap
          scalars are kept at every tap): every tap up to every_tap_until, then per_decade
          taps per decade (10^(j/per_decade) to two significant digits), plus the listed taps
        properties:
          every_tap_until: {type: integer, minimum: 0, maximum: 100000000, default: 100}
          per_decade: {type: integer, minimum: 0, maximum: 100, default: 10}
          taps: {type: array, maxItems: 100000, items: {type: integer, minimum: 0, maximum: 100000000}, default: []}
  # --- MC ---
  tap:
    type: object
    additionalProperties: false
    properties:
      mode: {enum: [lift, dilation], default: lift}
      gamma: {units: "d", type: number, minimum: 0, maximum: 100, description: "lift: the bed is raised by gamma d (at most 100 d)"}
      lam: {units: "1", type: number, minimum: 1, maximum: 100, description: "dilation: (y - d/2) -> lam (y - d/2)"}
      match_gamma: {units: "d", type: number, minimum: 0, maximum: 100,
                    description: "dilation: lam raising the initial bed's potential energy as a lift by match_gamma would"}
  settle:
    type: object
    additionalProperties: false
    properties:
      beta: {units: "(m g d)^-1", type: number, exclusiveMinimum: 0, default: .inf, description: "1/(m g d); .inf = only moves that do not raise a sphere"}
      delta0: {units: "d", type: number, exclusiveMinimum: 0, maximum: 5000, default: 0.1, description: "initial half-side of the trial cube, in d"}
      delta_min: {units: "d", type: number, exclusiveMinimum: 0, maximum: 5000, default: 1.0e-3}
      adapt_interval: {type: integer, minimum: 1, maximum: 1.0e+15, default: 10000}
      adapt_factor: {units: "1", type: number, exclusiveMinimum: 0, maximum: 1, default: 0.995}
      adapt_acceptance: {units: "1", type: number, minimum: 0, maximum: 1, default: 0.5}
      check_interval: {type: integer, minimum: 1, maximum: 1.0e+15, description: "steps between convergence checks (default 10^6 * N / 3456)"}
      check_interval_per_particle: {units: "1", type: number, exclusiveMinimum: 0, maximum: 1.0e+8, description: "the same, per particle"}
      tolerance: {units: "1", type: number, exclusiveMinimum: 0, default: 1.0e-3}
      consecutive: {type: integer, minimum: 1, maximum: 1000000, default: 2}
      monitor: {enum: [nu, nu_and_height], default: nu_and_height}
      height_tolerance: {units: "d", type: number, exclusiveMinimum: 0, default: 1.0e-3}
      max_steps: {type: integer, minimum: 1, maximum: 1.0e+15, description: "step budget of one settle (default 50000 per particle)"}
      max_steps_per_particle: {units: "1", type: number, exclusiveMinimum: 0, maximum: 1.0e+8}
  pour:
    type: object
    additionalProperties: false
    properties:
      delta0: {units: "d", type: number, exclusiveMinimum: 0, maximum: 5000, description: "MC: initial step size of the pour settle, in d (default 0.5)"}
      ke_threshold: {units: "J", type: number, exclusiveMinimum: 0, description: "DEM: kinetic energy per particle (J) below which the pour is settled (default 1e-8)"}
      max_time: {units: "s", type: number, exclusiveMinimum: 0, maximum: 1.0e+5, description: "DEM: longest pour (s) before it fails (default 10)"}
  # --- DEM ---
  material:
    type: object
    additionalProperties: false
    properties:
      diameter: {units: "m", type: number, exclusiveMinimum: 0, maximum: 10, default: 0.02, description: "m"}
      density: {units: "kg m-3", type: number, exclusiveMinimum: 0, maximum: 1.0e+6, default: 1200.0, description: "kg/m^3"}
      restitution: {units: "1", type: number, exclusiveMinimum: 0, maximum: 1, default: 0.9}
      friction: {units: "1", type: number, minimum: 0, maximum: 100, default: 0.1}
      k1: {units: "N m-1", type: number, exclusiveMinimum: 0, maximum: 1.0e+15, default: 1.0e+6, description: "loading stiffness, N/m (1e6: tap overlaps below 0.4 % d at Gamma = 2)"}
      k0_over_k1: {units: "1", type: number, exclusiveMinimum: 0, maximum: 1000, default: 0.8}
  gravity: {units: "m s-2", type: number, minimum: 0, maximum: 1000, description: "m/s^2, > 0 when drive.Gamma or drive.epsilon is given (DEM; default below, with the DEM defaults)"}
  drive:
    type: object
    additionalProperties: false
    properties:
      mode: {enum: [tap, vibration], default: tap}
      frequency: {units: "Hz", type: number, exclusiveMinimum: 0, maximum: 100000, default: 7.5,
                  description: "Hz; omega = 2 pi f.  A tap is a half-sine of duration 1/(2f): give frequency or duration"}
      amplitude_over_d: {units: "1", type: number, minimum: 0, maximum: 100, description: "A / d (give one of amplitude_over_d, Gamma, epsilon)"}
      Gamma: {units: "1", type: number, minimum: 0, maximum: 1000, description: "A omega^2 / g, the pulse's peak acceleration over g"}
      epsilon: {units: "1", type: number, minimum: 1, maximum: 1.0e+6,
                description: "1 + (A omega)^2 / (2 g h), h the bed height before the first tap: A is found from it then and kept"}
      duration: {units: "s", type: [number, "null"], exclusiveMinimum: 0, maximum: 1.0e+6, default: null,
                 description: "s, length of the floor motion: a vibration's (rounded up to whole half-periods), or a tap's, which sets frequency = 1/(2 duration) (null: 1/(2 frequency))"}
      relax_time: {units: "s", type: number, minimum: 0, maximum: 1.0e+5, default: 0.5, description: "s of relaxation after the motion"}
      relax_ke_threshold: {units: "J", type: [number, "null"], exclusiveMinimum: 0, default: null,
                           description: "J per particle: end the relaxation early below it"}
      relax_max: {units: "s", type: number, minimum: 0, maximum: 1.0e+5, default: 2.0, description: "s, cap of an early-ending relaxation"}
  integrator:
    type: object
    additionalProperties: false
    properties:
      dt: {units: "s", anyOf: [{type: number, exclusiveMinimum: 0, maximum: 1}, {const: auto}], default: auto}
      steps_per_collision: {units: "1", type: number, minimum: 1, maximum: 100000, default: 25, description: "dt = t_c / steps_per_collision"}
      force_dt: {type: boolean, default: false, description: "accept a dt above the stable bound"}
      skin: {units: "d", type: number, exclusiveMinimum: 0, maximum: 0.5, default: 0.1, description: "neighbour-list skin, in d"}
      overlap_limit: {units: "d", type: number, exclusiveMinimum: 0, exclusiveMaximum: 0.5, default: 0.05, description: "overlap (in d) that stops a run as unstable"}
      energy_growth: {units: "1", type: number, exclusiveMinimum: 0, default: 0.01, description: "growth of the undriven mechanical energy (N m g d) that stops a run"}
      check_interval: {type: integer, minimum: 1, maximum: 1.0e+12, default: 250, description: "steps between stability checks"}
  record:
    type: object
    additionalProperties: false
    properties:
      nu_time_series: {type: boolean, default: false}
      series_interval: {units: "s", type: number, minimum: 1.0e-6, default: 0.01, description: "s"}
# model-specific defaults live in the branches below (filled only for that model)
allOf:
  - if: {properties: {model: {const: mc}}}
    then:
      required: [tap]
      properties:
        pour: {properties: {delta0: {default: 0.5}}}
  - if: {properties: {model: {const: dem}}}
    then:
      required: [drive]
      properties:
        gravity: {default: 9.81}
        pour: {properties: {ke_threshold: {default: 1.0e-8}, max_time: {default: 10.0}}}
