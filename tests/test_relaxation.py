"""Protocol logic on stand-in models: the saddle escape along the lowest mode, the relaxation
retries, and a compression step's rearrangement branch and Π cap."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

import hydrogel_dolfinx.protocols.compression as compression
import hydrogel_dolfinx.protocols.relaxation as relaxation
from hydrogel_dolfinx.protocols.stepping import CompressionControl, StepController


class SaddleModel:
    """E(u) = −u₀² + ½u₀³ + u₁² on two dofs: a saddle at 0 whose unstable mode is e₀, lower
    on the side u₀ < 0; moves of sign ``blocked`` along e₀ are outside the model."""

    def __init__(self, blocked=()):
        self.comm = MPI.COMM_SELF
        self.u = SimpleNamespace(x=SimpleNamespace(array=np.zeros(2)))
        self.box = np.ones(2)
        self.contact_length = 1.0
        self.solver = self
        self.blocked = set(blocked)

    def lowest_mode(self):
        v = PETSc.Vec().createSeq(2, comm=MPI.COMM_SELF)
        v.setValues([0, 1], [-2.0, 0.0])  # unnormalised, either sign
        return -2.0, v

    def energy(self):
        u0, u1 = self.u.x.array
        if np.sign(u0) in self.blocked:
            return np.inf
        return -u0 * u0 + 0.5 * u0**3 + u1 * u1

    def set_state(self, u, box):
        self.u.x.array[:] = u


def test_saddle_escape_moves_along_the_lowest_mode_to_the_lower_side():
    model = SaddleModel()
    assert relaxation.escape_saddle(model)
    # a tenth of the contact length along e₀, on the lower side
    np.testing.assert_allclose(model.u.x.array, [-0.1, 0.0], rtol=0, atol=1e-15)
    model = SaddleModel(blocked={-1.0})
    assert relaxation.escape_saddle(model)
    np.testing.assert_allclose(model.u.x.array, [0.1, 0.0], rtol=0, atol=1e-15)
    # nowhere to go: the state stays as it was
    model = SaddleModel(blocked={-1.0, 1.0})
    assert not relaxation.escape_saddle(model)
    np.testing.assert_array_equal(model.u.x.array, [0.0, 0.0])


class ScriptedModel:
    """equilibrate() and negative_eigenvalues() return the scripted outcomes in turn."""

    def __init__(self, outcomes):
        self.outcomes = list(outcomes)  # (converged, negative_curvature, negative eigenvalues)
        self.solver = SimpleNamespace(max_it=40)
        self._negative = None

    def equilibrate(self):
        converged, curvature, self._negative = self.outcomes.pop(0)
        return SimpleNamespace(converged=converged, negative_curvature=curvature,
                               iterations=10, reason=2 if converged else -6)

    def negative_eigenvalues(self):
        return self._negative


@pytest.mark.parametrize("outcomes, escapes, negative", [
    ([(True, 0, 1), (True, 0, 0)], 1, 0),  # a saddle, left along the mode: a minimum
    ([(False, 3, None), (False, 3, None)], 1, -1),  # stalled on negative curvature: one escape
    ([(False, 0, None)], 0, -1),  # failed without negative curvature: no escape
    ([(True, 0, 2)] * 4, 3, 2),  # saddles all the way: retries exhausted
])
def test_relax_escapes_saddles_and_gives_up(monkeypatch, outcomes, escapes, negative):
    calls = []
    monkeypatch.setattr(relaxation, "escape_saddle", lambda model: calls.append(1))
    model = ScriptedModel(outcomes)
    result, found, iterations = relaxation.relax(model, retries=3)
    assert len(calls) == escapes and found == negative
    assert iterations == 10 * (escapes + 1) and not model.outcomes


class StepModel:
    """Records the affine maps of a compression step; the state is a box only."""

    def __init__(self):
        self.box, self.maps = np.array([10.0, 10.0]), []

    def get_state(self):
        return None, self.box.copy()

    def deform_affine(self, G):
        self.maps.append(G[0])
        self.box = self.box * G[0]

    def set_state(self, u, box):
        self.box = np.array(box)


class Recorder:
    def __init__(self, rows):
        self.rows, self.accepted, self.rejected = rows, [], []
        self.tangent = None  # no predictor: the affine start

    def accept(self, result, negative, iterations, wall, next_delta, step, rearranged=False):
        self.accepted.append((step, rearranged, next_delta))

    def reject(self, reason, iterations, next_delta):
        self.rejected.append((reason, iterations, next_delta))

    def say(self, *args):
        pass


def _step(monkeypatch, control, delta, outcomes, long_tried=False, rows=None):
    """Run one compression step whose relaxations give ``outcomes[long]`` (ok, iterations)."""
    tried = []

    def minimum(model, ctl, long):
        tried.append(long)
        ok, its = outcomes[long]
        return ok, SimpleNamespace(reason=2 if ok else -6), 0 if ok else -1, its

    monkeypatch.setattr(compression, "_minimum", minimum)
    model, controller = StepModel(), StepController(control, delta)
    recorder = Recorder(rows or [{"box_length": 10.0, "pressure": 1.0, "phi": 1.2}])
    outcome = compression._compression_step(model, controller, recorder, long_tried)
    return outcome, tried, model, controller, recorder


def test_a_failure_at_the_end_of_a_branch_is_relaxed_through_as_a_rearrangement(monkeypatch):
    c = CompressionControl(step=0.01, min_step=1e-4, rearrangement_steps=4)
    outcome, tried, model, ctl, rec = _step(monkeypatch, c, 2e-4,
                                            {False: (False, 40), True: (True, 200)})
    assert outcome == ("accepted", False) and tried == [False, True]
    assert rec.accepted == [(2e-4, True, c.step)]  # marked, and the next step starts afresh
    # the long relaxation starts again from the last accepted state, mapped once
    assert model.maps == [pytest.approx(math.exp(-2e-4))] * 2
    # one long relaxation per accepted state: if it was tried already, the step is cut
    outcome, tried, _, ctl, rec = _step(monkeypatch, c, 2e-4,
                                        {False: (False, 40), True: (True, 200)},
                                        long_tried=True)
    assert outcome == ("rejected", True) and tried == [False] and ctl.delta == 1e-4
    assert rec.rejected == [(-6, 40, 1e-4)]  # the work spent, counted


def test_a_failure_of_a_large_step_cuts_it_without_a_long_relaxation(monkeypatch):
    c = CompressionControl(step=0.01, min_step=1e-4, rearrangement_steps=4)
    outcome, tried, model, ctl, rec = _step(monkeypatch, c, 0.01,
                                            {False: (False, 40), True: (True, 200)})
    assert outcome == ("rejected", False) and tried == [False]
    assert ctl.delta == 0.005 and not rec.accepted and rec.rejected == [(-6, 40, 0.005)]
    assert np.array_equal(model.box, [10.0, 10.0])  # the last accepted state is restored
    # and a failure that halves below min_step ends the run
    outcome, *_ = _step(monkeypatch, c, 1.5e-4, {False: (False, 40), True: (False, 400)},
                        long_tried=True)
    assert outcome == ("failed", True)


def test_the_pressure_cap_shortens_the_step(monkeypatch):
    c = CompressionControl(step=0.04, max_step=0.05, max_pressure_step=0.5)
    rows = [{"box_length": 10.0, "pressure": 1.0, "phi": 1.2},
            {"box_length": 9.9, "pressure": 2.0, "phi": 1.22}]
    outcome, _, model, ctl, rec = _step(monkeypatch, c, 0.04,
                                        {False: (True, 20), True: (True, 0)}, rows=rows)
    cap = 0.5 / ((2.0 - 1.0) / math.log(10.0 / 9.9))
    assert outcome == ("accepted", False)
    assert model.maps == [pytest.approx(math.exp(-cap))] and rec.accepted[0][0] == cap
    assert ctl.delta == 0.04  # the cap does not change the controller's δ
