"""The step controller of the compression (pure): the Π cap, growth, cuts, branch ends."""

import math

import pytest

from hydrogel_dolfinx.parameters import ParameterError
from hydrogel_dolfinx.protocols.stepping import (
    CompressionControl,
    StepController,
    pressure_cap,
    reached,
)


def _rows(box, pressure):
    return [{"box_length": b, "pressure": p, "phi": 1.0} for b, p in zip(box, pressure,
                                                                         strict=True)]


def test_pressure_cap_limits_the_rise_of_pi_and_the_overshoot():
    c = CompressionControl(target_pressure=10.0, max_pressure_step=0.5, max_step=0.05)
    assert pressure_cap(_rows([10.0], [1.0]), c) == 0.05  # one row: no slope yet
    # slope dΠ/dδ = 2 / ln(10/9.5) ≈ 39: 0.5 NkT of rise is δ = 0.5/slope
    rows = _rows([10.0, 9.5], [1.0, 3.0])
    slope = 2.0 / math.log(10.0 / 9.5)
    assert pressure_cap(rows, c) == pytest.approx(0.5 / slope)
    # near the target: aim 2 % past it so that the last step reaches it
    rows = _rows([10.0, 9.5], [9.0, 9.9])
    slope = 0.9 / math.log(10.0 / 9.5)
    assert pressure_cap(rows, c) == pytest.approx(1.02 * 0.1 / slope)
    # never below min_step, never a cap while Π falls (a rearrangement)
    assert pressure_cap(_rows([10.0, 9.5], [9.0, 9.99999]), c) == c.min_step
    assert pressure_cap(_rows([10.0, 9.5], [3.0, 2.0]), c) == c.max_step


def test_controller_grows_after_easy_steps_and_halves_after_failures():
    c = CompressionControl(step=0.01, min_step=1e-3, max_step=0.05, easy_iterations=8)
    ctl = StepController(c, c.step)
    rows = _rows([10.0, 9.99], [0.0, 0.0])  # no Π slope: no cap
    assert ctl.propose(rows) == 0.01
    assert ctl.accept(iterations=8) == pytest.approx(0.015)  # easy: ×1.5
    assert ctl.accept(iterations=9) == pytest.approx(0.015)  # not easy: kept
    for _ in range(10):
        ctl.accept(iterations=1)
    assert ctl.delta == 0.05  # capped at max_step
    # the cap shortens one step without changing δ
    steep = _rows([10.0, 9.99], [1.0, 2.0])
    assert pressure_cap(steep, c) < 0.05
    assert ctl.propose(steep) == pressure_cap(steep, c) and ctl.delta == 0.05
    # a failure halves the step that failed; below min_step the run fails
    assert ctl.reject(0.004) and ctl.delta == 0.002
    assert not ctl.reject(0.0015)
    # branch end: a failure at or below rearrangement_steps × min_step
    assert ctl.at_branch_end(4e-3) and not ctl.at_branch_end(4.01e-3)


def test_a_rearrangement_restarts_the_step():
    c = CompressionControl(step=0.01, min_step=1e-4, max_step=0.05)
    ctl = StepController(c, 2e-4)
    assert ctl.accept(iterations=100, rearranged=True) == c.step
    # an easy rearrangement grows from the step that was used
    ctl = StepController(c, 2e-4)
    assert ctl.accept(iterations=3, rearranged=True) == pytest.approx(3e-4)


def test_targets_and_parameter_errors_name_the_parameter():
    c = CompressionControl(target_pressure=None, target_phi=1.5)
    assert reached({"pressure": 99.0, "phi": 1.5}, c)
    assert not reached({"pressure": 99.0, "phi": 1.49}, c)
    for kwargs, name in [({"step": -1.0}, "step"), ({"min_step": 0.02}, "min_step"),
                         ({"max_step": 0.001}, "max_step"),
                         ({"target_pressure": None}, "target_pressure"),
                         ({"jamming_overlap": 0.3}, "jamming_overlap"),
                         ({"saddle_retries": -1}, "saddle_retries")]:
        with pytest.raises(ParameterError) as err:
            CompressionControl(**kwargs)
        assert err.value.parameter == name and str(err.value).startswith(name)
