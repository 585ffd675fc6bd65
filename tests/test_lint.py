"""`snakemake --lint` finds nothing to fix, for every shipped configuration and the test
configuration: the linter reads the rules the configuration includes, so each one is
linted on its own.  One Snakemake process per configuration (a second or two each on an
idle core), as many at once as there are cores."""
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = sorted(p.relative_to(ROOT).as_posix()
                 for p in [*(ROOT / "config").glob("*.yaml"), *(ROOT / ".test" / "config").glob("*.yaml")])
CLEAN = "Congratulations, your workflow is in a good condition!"


def lint(workdir, name):
    """(exit status, what the linter printed but its all-clear) of one configuration."""
    proc = subprocess.run([sys.executable, "-m", "snakemake", "--lint", "-s", str(ROOT / "Snakefile"),
                           "-d", str(workdir), "--configfile", str(workdir / name)],
                          capture_output=True, text=True, cwd=workdir, timeout=300)
    return proc.returncode, (proc.stdout + proc.stderr).replace(CLEAN, "").strip()


@pytest.fixture(scope="module")
def lints(tmp_path_factory):
    """{config: (exit status, lints)} of every configuration, linted in a copy of config/
    and .test/ (the scenes the configs name, at the same relative paths): linting parses
    the workflow, which validates every scene and checks the results folder of its
    working directory, so it runs there, not in the repository."""
    d = tmp_path_factory.mktemp("lint")
    for folder in ("config", ".test"):
        shutil.copytree(ROOT / folder, d / folder)
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        return dict(zip(CONFIGS, pool.map(lambda name: lint(d, name), CONFIGS)))


@pytest.mark.parametrize("name", CONFIGS)
def test_snakemake_lint_is_clean(lints, name):
    status, found = lints[name]
    assert status == 0 and not found, f"snakemake --lint on {name} (exit status {status}):\n{found}"
