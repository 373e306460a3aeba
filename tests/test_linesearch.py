"""The golden-section minimum along a cut Newton step (pure Python)."""

import math

import pytest

from hydrogel_dolfinx.solver.linesearch import golden_minimum

BRACKET = ((math.sqrt(5.0) - 1.0) / 2.0) ** 6  # the final bracket of 6 reductions of [0, 1]


def test_a_unimodal_minimum_lies_within_the_final_bracket():
    calls = []

    def f(t):
        calls.append(t)
        return (t - 0.3) ** 2

    t, value = golden_minimum(f, 6)
    assert abs(t - 0.3) < BRACKET and value == pytest.approx((t - 0.3) ** 2)
    assert len(calls) == len(set(calls)) == 8  # each point once: reductions + 2


def test_infinite_values_beyond_a_collision_are_avoided():
    # the energy rises steeply before +∞ (a barrier before a collision at t = 0.6)
    def f(t):
        return -t if t < 0.5 else (-0.5 + 100 * (t - 0.5) ** 2 if t < 0.6 else math.inf)

    t, value = golden_minimum(f, 6)
    assert abs(t - 0.5) < BRACKET and math.isfinite(value)


def test_a_falling_energy_keeps_the_whole_step():
    assert golden_minimum(lambda t: -t, 6) == (1.0, -1.0)


def test_at_least_one_reduction():
    with pytest.raises(ValueError, match="reductions"):
        golden_minimum(lambda t: t, 0)
