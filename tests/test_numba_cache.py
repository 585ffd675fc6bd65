"""Compiled kernels are never reused after the code they inline has changed."""
import shutil
import subprocess
import sys
from pathlib import Path

import simcore

LAW = "from numba import njit\n\n\n@njit(cache=True, inline='always')\ndef law():\n    return {}\n"
KERNEL = "from numba import njit\n\nfrom .law_probe import law\n\n\n@njit(cache=True)\ndef kernel():\n    return law()\n"


def test_a_kernel_recompiles_when_a_law_it_inlines_changes(tmp_path):
    """Numba checks a cached function only against its own source file; the package names
    its cache by all of its sources, so editing the law alone must change the result."""
    package = tmp_path / "simcore"
    shutil.copytree(Path(simcore.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__"))
    (package / "kernel_probe.py").write_text(KERNEL)

    def run():
        out = subprocess.run([sys.executable, "-c", "from simcore.kernel_probe import kernel; print(kernel())"],
                             cwd=tmp_path, capture_output=True, text=True, check=True,
                             env={"PATH": "", "PYTHONPATH": str(tmp_path), "NUMBA_CACHE_DIR": ""})
        return float(out.stdout)

    (package / "law_probe.py").write_text(LAW.format(1.0))
    assert run() == 1.0 and run() == 1.0                # compiled, then from the cache
    (package / "law_probe.py").write_text(LAW.format(2.0))
    assert run() == 2.0
