# The MC study at the reference scale: 3456 spheres on 12d x 12d, lift and
# dilation taps over gamma = 0.1 ... 0.5 (dilation at the lambda that raises the
# initial bed's potential energy as the lift does), poured and crystal starts.
# Low intensities need 1e4-1e5 taps to reach a steady state: run
# `taprelax plan config/paper_mc.yaml` first (its cost at the taps below) and
# raise `taps` later -- each realization continues from its checkpoint.
sweeps:
  mc_lift:                        # poured and crystal starts in one cube: nu_inf(gamma) for each
    scene: config/scenes/mc_reference.yaml
    sweep:
      tap.gamma: {start: 0.1, stop: 0.5, step: 0.05}
      initial.state: [poured, crystal]
    seeds: 10
    taps: 1000
    analyses: [nu_vs_tap, fits, profiles, coordination, voronoi]
  mc_dilation_poured:
    scene: config/scenes/mc_reference.yaml
    set: {tap.mode: dilation}
    sweep:
      tap.match_gamma: {start: 0.1, stop: 0.5, step: 0.05}
    seeds: 10
    taps: 1000
    analyses: [nu_vs_tap, fits]
comparisons:
  lift_vs_dilation:              # equal potential-energy increase: lambda matched to each gamma
    sweeps: [mc_lift, mc_dilation_poured]
    title: "lift against dilation at equal potential-energy increase"
