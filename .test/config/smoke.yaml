# CI smoke sweeps: the smallest ensembles that exercise every stage and every analysis.
sweeps:
  smoke:
    scene: .test/config/scenes/mc_tiny.yaml
    sweep:
      tap.gamma: [0.2, 0.4]
    seeds: 2
    taps: 2
    segment: {taps: 1}          # chained: taps 0-1 and 2 run as two jobs per realization
    analyses: [nu_vs_tap, fits, profiles, coordination, voronoi]
    options:
      voronoi: {floor_margin: 1.0, surface_margin: 1.0}   # a 5 d bed has no room for 2 d margins
  smoke_dilation:
    scene: .test/config/scenes/mc_tiny.yaml
    set: {tap.mode: dilation}
    sweep:
      tap.match_gamma: [0.2]
    seeds: 2
    taps: 2
    analyses: [nu_vs_tap]
  smoke_dem:
    scene: config/scenes/dem_small.yaml
    set:
      n_particles: 72
      box: {lx: 4.0, lz: 4.0}
      record: {nu_time_series: true, series_interval: 0.02}
    sweep:
      drive.Gamma: [1.0, 2.0]
      drive.frequency: [7.5, 15.0]
    seeds: 2
    taps: 1
    analyses: [nu_vs_tap, portrait, nu_vs_time]
comparisons:
  lift_vs_dilation:
    sweeps: [smoke, smoke_dilation]
    title: "lift against dilation at equal potential-energy increase"
