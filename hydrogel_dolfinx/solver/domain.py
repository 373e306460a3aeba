"""The domain of the Flory–Rehner energy, ``J = det F > 1``, as an item of the minimiser.

The mixing term of W diverges as the gel approaches its dry volume (J → 1), and an inverted
element (J ≤ 0) is meaningless, so a state is admissible only if

* ``J > 1`` at the energy's quadrature points (:data:`ENERGY_QUADRATURE`: one point for P1,
  where J is constant per cell; degree 4 for P2, where F is linear in a cell), and
* for P2, ``J > 0`` at the six Lagrange nodes of every cell (no inverted element; J can come
  closer to 1 there than anywhere the energy looks).

**Fraction to the boundary.** Along a step ``F(α) = F0 + α G`` (G the gradient of the step),
``det F(α) − f = c0 + c1 α + c2 α²`` is exactly quadratic in 2D, so the first α where J reaches
the floor ``f`` at any monitored point has a closed form; :meth:`JacobianDomain.max_step`
returns τ times the smallest such root (τ < 1 keeps the step strictly inside).
"""

from __future__ import annotations

import basix
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from hydrogel_dolfinx import jit

__all__ = ["ENERGY_QUADRATURE", "JacobianDomain", "energy_measure", "fraction_to_boundary",
           "jacobian_points", "node_points"]

# quadrature degree of the energy on P1 / P2 triangles: P1 has a constant integrand (one
# point is exact); P2 has F linear in the cell, and degree 4 integrates its polynomial parts
# exactly. The energy is defined where it is evaluated, so J > 1 is required at these points.
ENERGY_QUADRATURE = {1: 1, 2: 4}


def energy_measure(mesh, degree: int) -> ufl.Measure:
    """``dx`` with the quadrature of :data:`ENERGY_QUADRATURE` for Lagrange ``degree``."""
    return ufl.dx(domain=mesh, metadata={"quadrature_degree": ENERGY_QUADRATURE[degree]})


def jacobian_points(degree: int) -> np.ndarray:
    """Reference points where J > 1 is required: the energy's quadrature points."""
    return basix.make_quadrature(basix.CellType.triangle, ENERGY_QUADRATURE[degree])[0]


def node_points(degree: int) -> np.ndarray:
    """The Lagrange nodes of a P2 triangle, where J > 0 is required (none for P1)."""
    if degree == 1:
        return np.zeros((0, 2))
    return np.array([[0, 0], [1, 0], [0, 1], [0.5, 0], [0.5, 0.5], [0, 0.5]], dtype=float)


def fraction_to_boundary(F0: np.ndarray, G: np.ndarray, tau: float, floor: float = 1.0
                         ) -> float:
    """Largest α ≤ 1 with det(F0 + α' G) > floor for all α' ≤ α/τ (2D, over points (n, 2, 2)).

    det(F0 + αG) − floor = c0 + c1 α + c2 α² with c0 = det F0 − floor > 0.
    """
    if F0.size == 0:
        return 1.0
    c0 = _det(F0) - floor
    c1 = F0[:, 0, 0] * G[:, 1, 1] + F0[:, 1, 1] * G[:, 0, 0] - F0[:, 0, 1] * G[:, 1, 0]
    c1 = c1 - F0[:, 1, 0] * G[:, 0, 1]
    c2 = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] * G[:, 1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = c1 * c1 - 4.0 * c2 * c0
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        r1 = np.where(np.abs(c2) > 1e-300, (-c1 - sq) / (2 * c2), -c0 / c1)
        r2 = np.where(np.abs(c2) > 1e-300, (-c1 + sq) / (2 * c2), np.inf)
    roots = np.concatenate([r1, r2])
    roots = roots[np.isfinite(roots) & (roots > 0)]
    alpha_max = roots.min() if roots.size else np.inf
    return float(min(1.0, tau * alpha_max))


class _GradientAt:
    """∇(a function) at fixed reference points of every local cell, as F = I + ∇u."""

    def __init__(self, f: fem.Function, points: np.ndarray):
        mesh = f.function_space.mesh
        self._expr = jit.expression(ufl.grad(f), points) if len(points) else None
        self._mesh = mesh
        # owned + ghost cells: a ghost is checked twice, which is harmless
        self._cells = np.arange(mesh.topology.index_map(mesh.topology.dim).size_local,
                                dtype=np.int32)

    def __call__(self) -> np.ndarray:
        """(n, 2, 2) gradients; (0, 2, 2) without points or cells."""
        if self._expr is None or self._cells.size == 0:
            return np.zeros((0, 2, 2))
        return self._expr.eval(self._mesh, self._cells).reshape(-1, 2, 2)


def _det(F: np.ndarray) -> np.ndarray:
    """det of each 2×2 of ``F`` (n, 2, 2), by the formula the step limit's ``c0`` uses (and
    about 100× faster than ``np.linalg.det``'s LU on many small matrices)."""
    return F[:, 0, 0] * F[:, 1, 1] - F[:, 0, 1] * F[:, 1, 0]


def _global_min(comm: MPI.Comm, F: np.ndarray) -> float:
    local = float(_det(F).min()) if F.size else np.inf
    return float(comm.allreduce(local, MPI.MIN))


class JacobianDomain:
    """J > 1 at the energy's points (and J > 0 at the P2 nodes) of the displacement ``u``.

    An energy item without energy: :meth:`max_step` is the fraction to the boundary of the
    module docstring, :meth:`admissible` the domain test. ``tau`` < 1 is the share of the
    distance to the boundary a step may use.
    """

    def __init__(self, u: fem.Function, tau: float = 0.9):
        V = u.function_space
        if V.mesh.geometry.dim != 2:
            raise ValueError("JacobianDomain is written for 2D meshes")
        degree = V.ufl_element().embedded_superdegree
        self.comm = V.mesh.comm
        self.tau = tau
        self._step = fem.Function(V)
        self._F = _GradientAt(u, jacobian_points(degree))
        self._G = _GradientAt(self._step, jacobian_points(degree))
        self._F_nodes = _GradientAt(u, node_points(degree))
        self._G_nodes = _GradientAt(self._step, node_points(degree))
        self._cache: tuple[float, float] | None = None

    # -- measurements ------------------------------------------------------------------------
    def min_J(self) -> float:
        """Smallest J over the energy's points of all cells (global)."""
        return self._minima()[0]

    def min_J_nodes(self) -> float:
        """Smallest J at the P2 nodes (global; +∞ for P1)."""
        return self._minima()[1]

    def _minima(self) -> tuple[float, float]:
        if self._cache is None:
            eye = np.eye(2)
            self._cache = (_global_min(self.comm, self._F() + eye),
                           _global_min(self.comm, self._F_nodes() + eye))
        return self._cache

    # -- item interface ----------------------------------------------------------------------
    def update(self, u: fem.Function) -> None:
        self._cache = None

    def energy(self) -> float:
        return 0.0

    def add_residual(self, b) -> None:
        pass

    def add_jacobian(self, A) -> None:
        pass

    def insert_sparsity(self, pattern) -> None:
        pass

    def admissible(self) -> bool:
        min_J, min_nodes = self._minima()
        return min_J > 1.0 and min_nodes > 0.0

    def violation(self) -> str:
        return (f"min J = {self.min_J():.6g} (must be > 1)" + (
            f", min J at the P2 nodes = {self.min_J_nodes():.6g} (must be > 0)"
            if np.isfinite(self.min_J_nodes()) else ""))

    def max_step(self, u: fem.Function, du: fem.Function) -> float:
        du.x.petsc_vec.copy(self._step.x.petsc_vec)
        self._step.x.scatter_forward()
        eye = np.eye(2)
        alpha = fraction_to_boundary(self._F() + eye, self._G(), self.tau)
        alpha = min(alpha, fraction_to_boundary(self._F_nodes() + eye, self._G_nodes(),
                                                self.tau, floor=0.0))
        return float(self.comm.allreduce(alpha, MPI.MIN))
