# Sweeps over the bed's size (finite-size effects): beds of different heights and floors,
# so the realizations' profiles have different numbers of bins.
sweeps:
  sizes_lx:
    scene: .test/config/scenes/mc_tiny.yaml
    sweep:
      box.lx: [3.0, 4.0]
    seeds: 2
    taps: 2
    analyses: [nu_vs_tap, fits, profiles, coordination, voronoi]
    options:
      voronoi: {floor_margin: 1.0, surface_margin: 1.0}   # a bed of a few d has no room for 2 d margins
  sizes_n:
    scene: .test/config/scenes/mc_tiny.yaml
    sweep:
      n_particles: [72, 96]
    seeds: 2
    taps: 2
    analyses: [nu_vs_tap, fits, profiles, coordination, voronoi]
    options:
      voronoi: {floor_margin: 1.0, surface_margin: 1.0}
