"""Provenance: which code and which libraries wrote a file.

Every file taprelax writes records the package version (with the git commit
when it runs from a checkout) and the versions of the libraries its numbers
depend on; the catalog records the same code version per row.
"""
import functools
import platform
import subprocess
from pathlib import Path

import analysis


@functools.lru_cache(maxsize=1)   # one git call per process, not one per file written
def code_version():
    """The version of the code that runs.

    Returns
    -------
    str
        The package version, followed by ``+g`` and the output of
        ``git describe --always --dirty`` when the package runs from a git
        checkout (e.g. ``0.1.0+g78e9850-dirty``).
    """
    here = Path(analysis.__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        if rev.returncode == 0 and rev.stdout.strip():
            return f"{analysis.__version__}+g{rev.stdout.strip()}"
    except (OSError, subprocess.SubprocessError):
        pass
    return analysis.__version__


@functools.lru_cache(maxsize=1)
def library_versions():
    """The versions of the interpreter and of the libraries the results depend on.

    Returns
    -------
    dict of str to str
        {"python", "numpy", "numba", "scipy", "xarray", "netCDF4"} -> version string.
    """
    import netCDF4
    import numba
    import numpy as np
    import scipy
    import xarray as xr
    return {"python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__,
            "scipy": scipy.__version__, "xarray": xr.__version__, "netCDF4": netCDF4.__version__}
