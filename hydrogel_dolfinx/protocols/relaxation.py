"""Relaxation of a packing to a local minimum of its energy.

:func:`relax` equilibrates and checks the Hessian's inertia: an accepted state is a stationary
point (SNES reason > 0 at ``atol``) with no negative eigenvalue beyond the rigid modes. A
converged saddle is left along its lowest eigenmode (:func:`escape_saddle`) and relaxed again.
:func:`long_relax` is the same with a larger Newton budget, for the events the ordinary budget
is not meant for: the first state past jamming (every contact forms at once) and the
rearrangement at the end of a branch of equilibria.
"""

from __future__ import annotations

import numpy as np
from mpi4py import MPI

__all__ = ["escape_saddle", "long_relax", "relax"]


def escape_saddle(model) -> bool:
    """Step along the lowest Hessian eigenmode, to the side of lower energy; the largest nodal
    move is a tenth of the contact range (enough to leave the saddle, not to jump a facet),
    halved while both sides leave the model (J ≤ 1, interpenetration). Returns False, with
    the state unchanged, if no admissible move was found."""
    _, mode = model.solver.lowest_mode()
    amp = model.comm.allreduce(float(np.abs(mode.array).max(initial=0.0)), MPI.MAX)
    direction = mode.array / max(amp, 1e-300)
    u0 = model.u.x.array.copy()
    n_own = direction.size

    def moved(sign: float, step: np.ndarray) -> np.ndarray:
        trial = u0.copy()
        trial[:n_own] += sign * step
        return trial

    for halvings in range(8):
        step = direction * 0.1 * model.contact_length * 0.5**halvings
        trials = []
        for sign in (1.0, -1.0):
            model.set_state(moved(sign, step), model.box)
            trials.append((model.solver.energy(), sign))
        energy, sign = min(trials)
        if np.isfinite(energy):
            model.set_state(moved(sign, step), model.box)
            return True
    model.set_state(u0, model.box)
    return False


def relax(model, retries: int):
    """Equilibrate to a local minimum; returns ``(result, negative eigenvalues, iterations)``
    (negative = −1 when the last solve did not converge).

    A converged saddle is left along the lowest eigenmode and relaxed again, up to
    ``retries`` times. A solve that stalled on negative curvature (the modified Newton step
    barely moves along an unstable direction whose gradient is tiny) gets one such escape; if
    that fails too, the state is unstable under this step (e.g. a surface about to crease) and
    the caller cuts the step back."""
    iterations = 0
    stalled = 0
    for attempt in range(retries + 1):
        result = model.equilibrate()
        iterations += result.iterations
        negative = model.negative_eigenvalues() if result.converged else -1
        if result.converged and negative == 0:
            break
        if not result.converged:
            stalled += 1
            if result.negative_curvature == 0 or stalled > 1:
                break
        if attempt < retries:
            escape_saddle(model)
    return result, negative, iterations


def long_relax(model, retries: int, budget: int):
    """:func:`relax` with ``budget`` Newton iterations per solve phase."""
    ordinary, model.solver.max_it = model.solver.max_it, budget
    try:
        return relax(model, retries)
    finally:
        model.solver.max_it = ordinary
