# The smallest useful MC bed (CI smoke sweeps): 72 spheres on a 4d x 4d floor.
model: mc
n_particles: 72
box: {lx: 4.0, lz: 4.0}
taps: 2
initial: {state: poured, fill_fraction: 0.3}
tap: {mode: lift, gamma: 0.25}
settle:
  check_interval_per_particle: 289.35
  max_steps_per_particle: 50000
observe: {margin: 1.0}
