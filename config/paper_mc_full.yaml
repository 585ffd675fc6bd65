# The MC study at full length: config/paper_mc.yaml run to 90 000 taps per
# realization, where the low intensities reach their steady state.  A
# realization runs far longer than a cluster job may, so it runs as a chain of
# jobs of at most 12 hours each (`segment`), every one continuing from the
# state the one before saved.  `taprelax plan config/paper_mc_full.yaml` gives
# core-hours, jobs and disk; the cluster guide in docs/ says how to run and
# watch it.
segment: {hours: 12}
sweeps:
  mc_lift:                        # poured and crystal starts in one cube: nu_inf(gamma) for each
    scene: config/scenes/mc_reference.yaml
    sweep:
      tap.gamma: {start: 0.1, stop: 0.5, step: 0.05}
      initial.state: [poured, crystal]
    seeds: 10
    taps: 90000
    analyses: [nu_vs_tap, fits, profiles, coordination, voronoi]
  mc_dilation_poured:
    scene: config/scenes/mc_reference.yaml
    set: {tap.mode: dilation}
    sweep:
      tap.match_gamma: {start: 0.1, stop: 0.5, step: 0.05}
    seeds: 10
    taps: 90000
    analyses: [nu_vs_tap, fits]
comparisons:
  lift_vs_dilation:              # equal potential-energy increase: lambda matched to each gamma
    sweeps: [mc_lift, mc_dilation_poured]
    title: "lift against dilation at equal potential-energy increase"
