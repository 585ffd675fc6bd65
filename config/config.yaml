# The default demo: small MC and DEM sweeps that draw real figures with error
# bars.  `snakemake --cores 2` runs it; config/README.md says what it costs.
sweeps:
  mc_demo:                       # hard-sphere MC, lift taps at three intensities
    # 288 spheres relax in tens of taps at gamma = 0.2-0.3 (tau ~ 10-30 taps): 50 taps
    # and 4 seeds resolve the plateau, so the KWW fits there are identifiable (not with
    # 8 taps, where every fit was an extrapolation); gamma = 0.5 stays loose.
    scene: config/scenes/mc_small.yaml
    sweep:
      tap.gamma: [0.2, 0.3, 0.5]
    seeds: 4
    taps: 50
    analyses: [nu_vs_tap, fits, profiles, coordination, voronoi]
  dem_demo:                      # DEM, half-sine taps at f = 7.5 Hz, two intensities
    scene: config/scenes/dem_small.yaml
    sweep:
      drive.Gamma: [0.5, 2.0]
    seeds: 2
    taps: 3
    analyses: [nu_vs_tap, profiles]
