# A reduced-scale reproduction of the study: every analysis, small enough for a
# workstation (config/README.md says what it costs).  Fewer spheres, taps and
# seeds than the paper, chosen so that the physics still shows:
#  - MC: densification from the floor up (profiles, n_bar map), <N_c> against
#    nu, Voronoi statistics of the poured beds and after the last tap, KWW / inverse-log fits and
#    nu_inf against gamma with its maximum;
#  - MC: lift against dilation at equal potential-energy increase, and poured
#    against crystal starts (comparisons);
#  - DEM: taps at Gamma = 0.5 and 2 (nu against taps and against time within a
#    tap, profiles), and the poured solids fraction against friction;
#  - DEM taps on MC-poured beds against DEM taps on DEM-poured beds at the same
#    Gamma (a comparison; each DEM realization starts from the MC bed of its seed).
sweeps:
  mc_gamma:
    scene: config/scenes/mc_small.yaml          # 288 spheres on 6d x 6d
    sweep:
      tap.gamma: [0.1, 0.2, 0.3, 0.4, 0.5, 0.7]
    seeds: 6
    taps: 100
    analyses: [nu_vs_tap, fits, profiles, coordination, voronoi]
    options:
      voronoi: {floor_margin: 1.5, surface_margin: 1.5}
  mc_dilation:                   # dilation with lambda matched to a gamma = 0.3 lift
    scene: config/scenes/mc_small.yaml
    set: {tap.mode: dilation}
    sweep:
      tap.match_gamma: [0.3]
    seeds: 6
    taps: 100
    analyses: [nu_vs_tap]
  mc_gamma_crystal:              # the same taps from the close-packed crystal (8 layers of 6 x 6)
    scene: config/scenes/mc_small.yaml
    set: {initial.state: crystal}
    sweep:
      tap.gamma: [0.1, 0.3, 0.5]
    seeds: 4
    taps: 100
    analyses: [nu_vs_tap, fits]
  dem_taps:
    scene: config/scenes/dem_small.yaml         # 144 spheres on 6d x 6d, K1 = 1e5 N/m
    set:
      record: {nu_time_series: true, series_interval: 0.01}
    sweep:
      drive.Gamma: [0.5, 2.0]
    seeds: 4
    taps: 10
    analyses: [nu_vs_tap, profiles, nu_vs_time]
  dem_pour_friction:
    scene: config/scenes/dem_small.yaml
    sweep:
      material.friction: [0.0, 0.1, 0.3, 0.6]
    seeds: 4
    taps: 0
    analyses: [nu_vs_parameter]
  mc_beds_for_dem:               # MC-poured beds of the DEM scene's size: 144 spheres on 6d x 6d
    scene: config/scenes/mc_small.yaml
    set: {n_particles: 144}
    seeds: 4
    taps: 0
    analyses: [nu_vs_tap]
  dem_taps_on_mc_beds:           # the taps of dem_taps, each starting from the MC bed of its seed
    scene: config/scenes/dem_small.yaml
    initial: {from_sweep: mc_beds_for_dem, tap: last}
    sweep:
      drive.Gamma: [0.5, 2.0]
    seeds: 4
    taps: 10
    analyses: [nu_vs_tap]
comparisons:
  lift_vs_dilation:
    sweeps: [mc_gamma, mc_dilation]
    title: "MC: lift against dilation at equal potential-energy increase"
  poured_vs_crystal:
    sweeps: [mc_gamma, mc_gamma_crystal]
    title: "MC: poured against crystal starts"
  dem_on_mc_vs_dem_beds:
    sweeps: [dem_taps, dem_taps_on_mc_beds]
    title: "DEM taps on DEM-poured against MC-poured beds, same Gamma"
