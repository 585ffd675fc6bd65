"""Discrete element tapping (docs/MODELS.md, the DEM): inelastic frictional soft spheres.

- `params`: the typed parameter records and the time-step choice,
- `laws`: the contact laws (Walton-Braun normal, Walton tangential) and their history record,
- `neighbours`: the half neighbour lists and the history carried across rebuilds,
- `contact_list`: the structure-of-arrays contact list the frictional forces run over,
- `kernels`: the Numba hot loops (velocity Verlet, forces),
- `simulation`: `DEMSimulation`, the pour / tap / vibration protocols and the
  instability checks.
"""
from .params import (DEMParams, Drive, Integrator, Material, Pour, Record, DEMTimestepError,
                     choose_dt, collision_time, shortest_collision_time, stable_dt_bound,
                     highest_contact_frequency)
from .simulation import DEMSimulation, DEMInstability, DEMNotSettled
from . import contact_list, kernels, laws, neighbours
from ..compiler import schedule_modules

# every kernel of the model compiled with LLVM's ilpmax machine scheduler (simcore/compiler.py):
# Walton's law loop gains from it; the schedule changes no result
schedule_modules(contact_list, kernels, laws, neighbours)

__all__ = ["DEMParams", "Drive", "Integrator", "Material", "Pour", "Record", "DEMTimestepError",
           "choose_dt", "collision_time", "shortest_collision_time", "stable_dt_bound",
           "highest_contact_frequency", "DEMSimulation", "DEMInstability", "DEMNotSettled"]
