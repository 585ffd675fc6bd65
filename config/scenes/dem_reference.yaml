# The reference DEM scene: 3456 acrylic-like spheres
# (d = 0.02 m, rho = 1200 kg/m^3, e = 0.9, mu = 0.1) on a 12d x 12d periodic
# floor, poured, then half-sine taps at f = 7.5 Hz with a/d = 0.4413 (Gamma = 2)
# and 0.5 s of relaxation.  K1 = 1e6 N/m keeps the tap overlaps below 0.4 % d
# (1.3 % d at 1e5); dt = t_c / 25 from the stiffest (unloading) spring.
model: dem
n_particles: 3456
box: {lx: 12.0, lz: 12.0}
taps: 3
initial: {state: poured, fill_fraction: 0.3}
material: {diameter: 0.02, density: 1200.0, restitution: 0.9, friction: 0.1, k1: 1.0e+6, k0_over_k1: 0.8}
gravity: 9.81
drive: {mode: tap, frequency: 7.5, amplitude_over_d: 0.4413, relax_time: 0.5}
integrator: {dt: auto, steps_per_collision: 25}
pour: {ke_threshold: 1.0e-8, max_time: 10.0}
observe: {margin: 2.0, snapshots: [0]}
