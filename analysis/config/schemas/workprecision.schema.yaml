$schema: "https://json-schema.org/draft/2020-12/schema"
title: taprelax work-precision configuration
description: >
  The `workprecision:` section read by workflow/scripts/workprecision.py
  (analysis.workprecision.run_all).  n is the number of steps per sphere-sphere
  collision time, dt = t_c / n.
type: object
additionalProperties: false
required: [workprecision]
properties:
  workprecision:
    type: object
    additionalProperties: false
    required: [collisions, bed, mc, ensemble]
    properties:
      default_n: {type: number, minimum: 1, default: 25}
      restitution_tolerance: {type: number, exclusiveMinimum: 0, default: 1.0e-3}
      ensemble_size: {type: integer, minimum: 1, default: 20}
      collisions:
        type: object
        additionalProperties: false
        required: [n_values]
        properties:
          n_values: {type: array, items: {type: number, minimum: 1}, minItems: 3}
          n_ref: {type: number, minimum: 1, default: 3200}
          fit_n_min: {type: number, minimum: 1, default: 50}
          phases: {type: integer, minimum: 1, default: 12}
          repeats: {type: integer, minimum: 1, default: 3}
          restitution: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.9}
          friction: {type: number, minimum: 0, default: 0.1}
          k1: {type: number, exclusiveMinimum: 0, default: 1.0e+6}
          normal_speed: {type: number, exclusiveMinimum: 0, default: 0.5}
          tangential_speed: {type: number, minimum: 0, default: 1.0}
      bed:
        type: object
        additionalProperties: false
        required: [scene, n_values, seeds]
        properties:
          scene: {type: string}
          set: {type: object}
          n_values: {type: array, items: {type: number, minimum: 1}, minItems: 2}
          seeds: {type: array, items: {type: integer, minimum: 0}, minItems: 1, uniqueItems: true}
          taps: {type: integer, minimum: 1, default: 2}
          n_pour: {type: number, minimum: 1, default: 25}
      mc:
        type: object
        additionalProperties: false
        required: [scene, tolerances, check_intervals_per_particle, seeds, delta0_values, adapt_factors]
        properties:
          scene: {type: string}
          set: {type: object}
          tolerances: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 1}
          check_intervals_per_particle: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 1}
          strict:
            type: object
            additionalProperties: false
            properties:
              tolerance: {type: number, exclusiveMinimum: 0}
              check_per_particle: {type: number, exclusiveMinimum: 0}
              consecutive: {type: integer, minimum: 1}
          seeds: {type: array, items: {type: integer, minimum: 0}, minItems: 1, uniqueItems: true}
          taps: {type: integer, minimum: 0, default: 3}
          delta0_values: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 1}
          adapt_factors: {type: array, items: {type: number, exclusiveMinimum: 0, maximum: 1}, minItems: 1}
      ensemble:
        type: object
        additionalProperties: false
        required: [realizations]
        properties:
          scene: {type: string}
          set: {type: object}
          realizations: {type: integer, minimum: 2}
          taps: {type: integer, minimum: 0, default: 3}
          threshold: {type: number, exclusiveMinimum: 0, default: 1.0e-3}
