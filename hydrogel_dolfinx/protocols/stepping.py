"""The parameters and the step controller of a quasi-static compression (pure Python).

Each FE step maps every node and the cell affinely, ``x → e^{−δ} x``, and re-equilibrates.
The step δ (in ln L) adapts:

* it is capped so that Π rises by at most ``max_pressure_step`` (extrapolated linearly from the
  last two states) and the target pressure is not overshot — the cap shortens this step only;
* a rejected step halves it (the last accepted state is restored); below ``min_step`` the run
  fails;
* an easy step (at most ``easy_iterations`` Newton iterations) grows the next one ×1.5, up to
  ``max_step``;
* a step that still fails at or below ``rearrangement_steps × min_step`` marks the end of a
  branch of equilibria (a fold: the packing must rearrange); the caller then tries one long
  relaxation, after which the step starts afresh at ``step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hydrogel_dolfinx.parameters import ParameterError, check_positive, from_dict, parameter

__all__ = ["CompressionControl", "StepController", "pressure_cap", "reached"]


@dataclass(frozen=True)
class CompressionControl:
    """How a compression proceeds and when it stops."""

    target_pressure: float | None = parameter(
        4.0, "stop at Π ≥ this (unset when only target_phi is given)", "NkT", states=False)
    target_phi: float | None = parameter(None, "stop at φ ≥ this", states=False)
    step: float = parameter(0.01, "initial compression step δ = −Δ ln L")
    min_step: float = parameter(1e-4, "smallest step; a step cut below it fails the run")
    max_step: float = parameter(0.05, "largest compression step")
    max_pressure_step: float = parameter(0.5, "largest Π increase per step, above jamming",
                                         "NkT")
    easy_iterations: int = parameter(8, "a step of at most this many Newton iterations grows "
                                     "the next one ×1.5")
    max_steps: int = parameter(2000, "most accepted states of a run", states=False)
    saddle_retries: int = parameter(3, "escapes from a saddle along the lowest mode per step")
    jamming_overlap: float = parameter(1e-2, "mean overlap (fraction of σ) of the rigid "
                                       "disks where the FE stage starts")
    shear_eps: float | None = parameter(1e-4, "strain ε of the μ step (none: no μ)")
    shear_min_pressure: float = parameter(0.01, "μ is measured at states above this Π", "NkT")
    rearrangement_steps: int = parameter(4, "a step failing at ≤ this many min_step ends a "
                                         "branch: one long relaxation follows")
    rearrangement_iterations: int = parameter(400, "Newton iterations per phase of that "
                                              "relaxation (and of the first state's)")
    predictor: str = parameter("tangent", "start of each step: tangent (affine map plus the "
                               "first-order non-affine response) or affine", kind="str",
                               choices=("tangent", "affine"))

    def __post_init__(self):
        if self.target_pressure is None and self.target_phi is None:
            raise ParameterError("target_pressure", "give target_pressure or target_phi")
        for name in ("target_pressure", "target_phi", "shear_eps"):
            if getattr(self, name) is not None:
                check_positive(self, name)
        check_positive(self, "step", "min_step", "max_step", "max_pressure_step",
                       "jamming_overlap", "shear_min_pressure", "max_steps",
                       "rearrangement_steps", "rearrangement_iterations")
        if not self.min_step <= self.step <= self.max_step:
            name = "min_step" if self.min_step > self.step else "max_step"
            raise ParameterError(name, f"steps must satisfy min_step <= step <= max_step, got "
                                 f"min_step {self.min_step}, step {self.step}, max_step "
                                 f"{self.max_step}")
        for name in ("easy_iterations", "saddle_retries"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 0:
                raise ParameterError(name, f"{name} must be an integer >= 0, got "
                                     f"{getattr(self, name)!r}")
        if self.predictor not in ("tangent", "affine"):
            raise ParameterError("predictor", "predictor must be tangent or affine, got "
                                 f"{self.predictor!r}")
        if not 0 < self.jamming_overlap < 0.2:
            raise ParameterError("jamming_overlap", "jamming_overlap must lie in (0, 0.2), "
                                 f"got {self.jamming_overlap!r}")

    @classmethod
    def from_dict(cls, values) -> CompressionControl:
        return from_dict(cls, values, "compression parameters")


def reached(row: dict, control: CompressionControl) -> bool:
    """The state of ``row`` meets a target."""
    if control.target_pressure is not None and row["pressure"] >= control.target_pressure:
        return True
    return control.target_phi is not None and row["phi"] >= control.target_phi


def pressure_cap(rows: list[dict], control: CompressionControl) -> float:
    """Largest δ keeping ΔΠ ≤ max_pressure_step and Π ≤ target, by linear extrapolation of
    the last two rows (``box_length``, ``pressure``)."""
    if len(rows) < 2:
        return control.max_step
    a, b = rows[-2], rows[-1]
    dlnL = math.log(a["box_length"] / b["box_length"])
    slope = (b["pressure"] - a["pressure"]) / dlnL if dlnL > 0 else 0.0
    if slope <= 1e-12:
        return control.max_step
    cap = control.max_pressure_step / slope
    if control.target_pressure is not None:
        remaining = control.target_pressure - b["pressure"]
        # aim slightly past the target so that the last step reaches it
        cap = min(cap, max(1.02 * remaining / slope, control.min_step))
    return max(cap, control.min_step)


@dataclass
class StepController:
    """The adaptive δ of the module docstring; ``delta`` is what a checkpoint stores."""

    control: CompressionControl
    delta: float

    def propose(self, rows: list[dict]) -> float:
        """The next step: δ, shortened by the pressure cap and ``max_step``."""
        return min(self.delta, pressure_cap(rows, self.control), self.control.max_step)

    def at_branch_end(self, step: float) -> bool:
        """A failure at this step means the branch of equilibria ended (not too large a step)."""
        return step <= self.control.rearrangement_steps * self.control.min_step

    def reject(self, step: float) -> bool:
        """Halve after a failure at ``step``; False once that falls below ``min_step``."""
        self.delta = 0.5 * step
        return self.delta >= self.control.min_step

    def accept(self, iterations: int, rearranged: bool = False) -> float:
        """δ for the step after an accepted one (a rearrangement starts a new branch afresh;
        an easy step grows δ ×1.5)."""
        following = self.control.step if rearranged else self.delta
        if iterations <= self.control.easy_iterations:
            following = min(1.5 * self.delta, self.control.max_step)
        self.delta = following
        return following
