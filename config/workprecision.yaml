# Work-precision studies (analysis/workprecision/): error against wall time for the DEM
# integrator, the MC settle criterion and the ensemble size.
workprecision:
  default_n: 25                  # the default dt = t_c / n being justified
  restitution_tolerance: 1.0e-3  # criterion (a): head-on restitution error below this at n and finer
  ensemble_size: 20              # criterion (b): bed bias below spread / sqrt(ensemble_size)
  collisions:                    # binary collisions, g = 0, dt = t_c(sphere-sphere) / n
    n_values: [5, 7, 10, 14, 20, 25, 35, 50, 70, 100, 140, 200, 280, 400]
    n_ref: 3200                  # the fine-dt reference where no analytic value exists
    fit_n_min: 50                # convergence order fitted over n >= this
    phases: 12                   # entry phases within a step; the error is the worst
    repeats: 3                   # wall time: fastest of this many identical runs
    restitution: 0.9
    friction: 0.1
    k1: 1.0e+6                   # N/m
    normal_speed: 0.5            # m/s
    tangential_speed: 1.0        # m/s (oblique; slides throughout: > 3.5 mu (1 + e) v_n)
  bed:                           # small tapped DEM bed, poured once per seed, then tapped at each n
    scene: config/scenes/dem_small.yaml
    set: {n_particles: 48, box.lx: 4.0, box.lz: 4.0}
    n_values: [10, 15, 25, 50, 100, 200]   # the last is the reference
    seeds: [0, 1, 2, 3]
    taps: 2
    n_pour: 25
  mc:                            # MC settle termination and step-size rule
    scene: config/scenes/mc_small.yaml
    set: {}
    tolerances: [1.0e-2, 1.0e-3, 1.0e-4]
    check_intervals_per_particle: [28.935, 289.35, 2893.5]   # reference: 10^6 / 3456 = 289.35
    strict: {tolerance: 1.0e-5, check_per_particle: 289.35, consecutive: 4}
    seeds: [0, 1, 2, 3, 4, 5]
    taps: 3
    delta0_values: [0.03, 0.1, 0.3]
    adapt_factors: [0.99, 0.995, 0.999]
  ensemble:
    scene: config/scenes/mc_small.yaml
    realizations: 16
    taps: 3
    threshold: 1.0e-3
