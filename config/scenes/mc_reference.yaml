# The reference MC scene: 3456 spheres on a 12d x 12d
# periodic floor, poured, lifted by gamma d = 0.25 d per tap.
# Paper settle rule: check every 10^6 steps, stop when the bulk solids fraction
# changed by less than 0.001 on two consecutive checks; step size from delta0,
# times 0.995 after every 10^4 steps with acceptance below 1/2.
# monitor: nu_and_height also asks the mean height to have settled (1e-3 d per
# check): after a lift the bulk nu alone does not move until the free surface
# does, and the literal rule (monitor: nu) stops before the bed has fallen.
model: mc
n_particles: 3456
box: {lx: 12.0, lz: 12.0}
taps: 20
initial: {state: poured, fill_fraction: 0.3}
tap: {mode: lift, gamma: 0.25}
pour: {delta0: 0.5}
settle:
  beta: .inf
  delta0: 0.1
  delta_min: 1.0e-3
  adapt_interval: 10000
  adapt_factor: 0.995
  adapt_acceptance: 0.5
  check_interval: 1000000
  tolerance: 1.0e-3
  consecutive: 2
  monitor: nu_and_height
  height_tolerance: 1.0e-3
observe: {margin: 2.0, y_lo: 0.0, bin_width: 0.05, contact_cutoff: 1.05, snapshots: [0]}
