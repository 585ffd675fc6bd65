"""Work-precision studies: how the error of what the project reports trades against its cost.

- `collisions`: DEM binary collisions against dt,
- `bed`: a small tapped DEM bed against dt,
- `mc`: the MC settle criterion, step-size rule and ensemble size,
- `criterion`: the criterion for the default dt and its check,
- `plots`: the figures,
- `study`: runs them all from a config section and writes the outputs.
"""
from analysis.workprecision.bed import dem_bed
from analysis.workprecision.collisions import CollisionSetup, collision_outcome, convergence_order, dem_collisions
from analysis.workprecision.criterion import defaults_check
from analysis.workprecision.mc import mc_ensemble, mc_settling, mc_step_rule
from analysis.workprecision.study import output_paths, run_all, summary, write_outputs

__all__ = ["CollisionSetup", "collision_outcome", "convergence_order", "dem_bed", "dem_collisions",
           "defaults_check", "mc_ensemble", "mc_settling", "mc_step_rule", "output_paths", "run_all",
           "summary", "write_outputs"]
