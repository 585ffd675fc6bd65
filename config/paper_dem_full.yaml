# The DEM study at full length: half-sine taps at f = 7.5 Hz, Gamma = 2 and
# Gamma = 0.5, 900 taps per realization (about 680 s of simulated time), 20
# seeds each.  Each realization runs as a chain of jobs of at most 4 hours
# (`segment`).  `taprelax plan config/paper_dem_full.yaml` gives core-hours,
# jobs and disk; the cluster guide in docs/ says how to run it.
segment: {hours: 4}
sweeps:
  dem_taps:
    scene: config/scenes/dem_reference.yaml
    set:
      record: {nu_time_series: true, series_interval: 0.01}
    sweep:
      drive.Gamma: [0.5, 2.0]
    seeds: 20
    taps: 900
    analyses: [nu_vs_tap, fits, profiles, coordination, nu_vs_time]
