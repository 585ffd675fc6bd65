"""simcore.compiler's machine schedule: the ilpmax machine scheduler is set for exactly one outermost
compilation of a wrapped dispatcher and set back after it, also when it fails."""
import numpy as np
import pytest
from numba import njit

import simcore.compiler as schedule


@pytest.fixture
def settings(monkeypatch):
    calls = []
    monkeypatch.setattr(schedule, "_set_scheduler", calls.append)
    return calls


def test_a_caller_and_its_callee_compile_under_one_setting(settings):
    @njit
    def callee(x):
        return 2.0 * x

    @njit
    def caller(x):
        return callee(x) + 1.0

    schedule.parallel_schedule(callee)
    schedule.parallel_schedule(caller)
    assert caller(1.5) == 4.0
    # the callee compiles inside the caller's compilation: set back only when the caller is done
    assert settings == ["ilpmax", "default"]
    assert schedule._depth == 0


def test_a_failed_compilation_sets_the_default_back(settings):
    @njit
    def bad(x):
        return x.no_such_attribute

    schedule.parallel_schedule(bad)
    with pytest.raises(Exception):
        bad(np.zeros(3))
    assert settings == ["ilpmax", "default"]
    assert schedule._depth == 0


def test_the_dem_kernels_are_wrapped_and_the_mc_kernel_is_not():
    from simcore import mc
    from simcore.dem import contact_list, kernels
    for f in (kernels.advance_frictional, kernels.initial_forces_frictional, contact_list.forces):
        assert "compile" in vars(f), f
    assert not any("compile" in vars(f) for f in vars(mc).values() if hasattr(f, "py_func"))
