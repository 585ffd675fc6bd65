"""taprelax analysis: scenes, realization files, ensembles, fits and figures.

Turns simcore's arrays into self-describing datasets; never reaches back into
how a realization is computed beyond the simulation interface
(`analysis.run.realization`).
"""
__version__ = "0.1.0"
