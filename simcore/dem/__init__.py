"""Discrete element tapping (SPEC "Model 2"): inelastic frictional soft spheres.

- `params`: the typed parameter records and the time-step choice,
- `kernels`: the Numba hot loops (velocity Verlet, forces, neighbour lists),
- `simulation`: `DEMSimulation`, the pour / tap / vibration protocols and the
  instability checks.
The contact laws themselves live in `simcore.dem.laws`.
"""
from .params import (DEMParams, Drive, Integrator, Material, Pour, Record, DEMTimestepError,
                     choose_dt, collision_time, shortest_collision_time, stable_dt_bound,
                     highest_contact_frequency)
from .simulation import DEMSimulation, DEMInstability, DEMNotSettled

__all__ = ["DEMParams", "Drive", "Integrator", "Material", "Pour", "Record", "DEMTimestepError",
           "choose_dt", "collision_time", "shortest_collision_time", "stable_dt_bound",
           "highest_contact_frequency", "DEMSimulation", "DEMInstability", "DEMNotSettled"]
