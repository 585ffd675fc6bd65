# The vibration portrait: 8000 spheres on 25d x 25d,
# continuous sinusoidal vibration for 5 s then relaxation, over a/d = 0.02 ...
# 0.48 and f = 10 ... 90 Hz.  Each realization has one "tap" (the vibration
# episode); the improvement is (nu(1) - nu(0)) / nu(0).
sweeps:
  portrait:
    scene: config/scenes/dem_reference.yaml
    set:
      n_particles: 8000
      box: {lx: 25.0, lz: 25.0}
      drive: {mode: vibration, frequency: 10.0, amplitude_over_d: 0.1, duration: 5.0, relax_time: 0.5}
    sweep:
      drive.amplitude_over_d: {start: 0.02, stop: 0.48, num: 7}
      drive.frequency: {start: 10.0, stop: 90.0, num: 5}
    seeds: 3
    taps: 1
    analyses: [nu_vs_tap, portrait]
