"""Work-precision studies: error against wall time (see `study`)."""
from analysis.workprecision.study import *  # noqa: F401,F403
