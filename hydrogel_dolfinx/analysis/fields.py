"""Local fields of a packing state: per-element pressure and shear response, particle centroids.

With ``F = I + ∇u`` (∇ = ∇_X, dry reference), ``J = det F`` and the current position
``x = X + u``:

    Π         = −tr σ / 2,   J σ = P Fᵀ                  (osmotic pressure, Cauchy)
    γ         = ((∇_x δu)_xx − (∇_x δu)_yy) / (2ε),   ∇_x δu = ∇_X δu F⁻¹
    δu_na     = δu − ε D x,   D = diag(1, −1)           (non-affine part of a shear increment)
    c_k       = ∫_k x J dX / ∫_k J dX                  (current area centroid of particle k)

where ``δu`` is the response to the axial shear ``x → (1 + ε) x, y → (1 − ε) y``
(:func:`shear_increment`), so that an affine response gives γ = 1 and δu_na = 0.

Element values are cell averages over the *current* cell, ``f_c = ∫_c f J dX / ∫_c J dX``,
i.e. the L2 projection onto DG0 in the current configuration (DG0 has a diagonal mass matrix,
so no solve is needed). For P1, F is constant per cell and this is the value at any point of
the cell. For P2 the integrals use a degree-4 rule: exact for the area, the centroid, the
centroid increments and γ (``J ∇_x δu = ∇_X δu adj F`` is a polynomial), approximate only for
the logarithmic mixing part of Π. All functions reduce over MPI themselves; arrays returned
per particle are the same on every rank.
"""

from __future__ import annotations

import weakref

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from hydrogel_dolfinx.analysis.shear import PackingStrain, sheared_equilibrium
from hydrogel_dolfinx.geometry import particle_cells
from hydrogel_dolfinx.material import deformation_gradient, kirchhoff_stress

__all__ = ["centroid_increments", "local_fields", "particle_centroids", "shear_increment"]

D_SHEAR = np.array([1.0, -1.0])  # diagonal of D: the axial shear direction


def shear_increment(model, eps: float = 1e-4):
    """δu = u(ε) − u(0): the re-equilibrated response to x → (1+ε) x, y → (1−ε) y.

    Returns ``(du, result)`` with ``du`` in the layout of ``model.u.x.array`` (ghosts included,
    affine part included) and the :class:`~hydrogel_dolfinx.solver.minimiser.SolveResult`. The
    unsheared state (u and cell) is restored exactly, also when the solve fails
    (RuntimeError); see :func:`~hydrogel_dolfinx.analysis.shear.sheared_equilibrium`.
    """
    result, _, du = sheared_equilibrium(PackingStrain(model), eps)
    return du, result


class _Forms:
    """Compiled per-cell integrals of one model (compiled once: JIT is the costly part)."""

    def __init__(self, model):
        mesh = model.mesh
        degree = model.V.ufl_element().embedded_superdegree
        # exact for every polynomial integrand below (see the module docstring)
        dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 2 * degree})
        self.Q = fem.functionspace(mesh, ("DG", 0))
        Q2 = fem.functionspace(mesh, ("DG", 0, (2,)))
        self.w = fem.Function(model.V)  # holds δu
        q, q2 = ufl.TestFunction(self.Q), ufl.TestFunction(Q2)
        F = deformation_gradient(model.u)
        J = ufl.det(F)
        n_omega, chi, _ = model.materials
        tau = kirchhoff_stress(F, n_omega, chi)
        x = ufl.SpatialCoordinate(mesh) + model.u
        adj = ufl.as_matrix([[F[1, 1], -F[0, 1]], [-F[1, 0], F[0, 0]]])  # J F⁻¹
        g = ufl.grad(self.w) * adj  # J ∇_x δu
        self.area = fem.form(J * q * dx)
        self.pressure = fem.form(-0.5 * ufl.tr(tau) * q * dx)
        self.shear = fem.form(0.5 * (g[0, 0] - g[1, 1]) * q * dx)
        self.moment = fem.form(J * ufl.inner(x, q2) * dx)
        self.increment = fem.form(J * ufl.inner(self.w, q2) * dx)
        self.n_owned = self.Q.dofmap.index_map.size_local
        self.particle = self._particle_function(model)
        self.particle_of_cell = self.particle.x.array[: self.n_owned].astype(np.int64)

    def _particle_function(self, model) -> fem.Function:
        f = fem.Function(self.Q, name="particle")
        dofs = self.Q.dofmap.list[:, 0]
        for k in range(model.packing.n_particles):
            f.x.array[dofs[particle_cells(model.mesh_data, k)]] = k
        f.x.scatter_forward()  # ghost cells take the owner's value
        return f

    def integrals(self, form, bs: int = 1) -> np.ndarray:
        """∫_c (integrand) for the owned cells, shape (n_owned, bs)."""
        vec = fem.assemble_vector(form)
        # DG0 dofs of owned cells are owned and get contributions from their cell only
        return vec.array.reshape(-1, bs)[: self.n_owned]

    def cell_averages(self, form) -> np.ndarray:
        return self.integrals(form)[:, 0] / self.integrals(self.area)[:, 0]


_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _forms(model) -> _Forms:
    if model not in _CACHE:
        _CACHE[model] = _Forms(model)
    return _CACHE[model]


def _per_particle_means(model, forms: _Forms, form) -> np.ndarray:
    """Σ_c∈k ∫_c v J dX / Σ_c∈k ∫_c J dX for a vector integrand form, every rank."""
    n = model.packing.n_particles
    k = forms.particle_of_cell
    num = np.column_stack([np.bincount(k, w, minlength=n) for w in forms.integrals(form, 2).T])
    den = np.bincount(k, forms.integrals(forms.area)[:, 0], minlength=n)
    num = model.comm.allreduce(num, MPI.SUM)
    den = model.comm.allreduce(den, MPI.SUM)
    return num / den[:, None]


def particle_centroids(model) -> np.ndarray:
    """(N, 2) current centroids c_k = ∫_k x J dX / ∫_k J dX (unwrapped positions)."""
    forms = _forms(model)
    return _per_particle_means(model, forms, forms.moment)


def centroid_increments(model, du: np.ndarray) -> np.ndarray:
    """(N, 2) J-weighted particle means of δu, ∫_k δu J dX / ∫_k J dX (J of the current u)."""
    forms = _forms(model)
    forms.w.x.array[:] = du
    return _per_particle_means(model, forms, forms.increment)


def _dg0(forms: _Forms, name: str, owned_values) -> fem.Function:
    f = fem.Function(forms.Q, name=name)
    f.x.array[: forms.n_owned] = owned_values
    f.x.scatter_forward()
    return f


def local_fields(model, du: np.ndarray | None = None, eps: float | None = None,
                 facet_counts=None) -> dict[str, fem.Function]:
    """Element fields of the current state (see the module docstring).

    Always ``"pressure"`` (DG0 Π) and ``"particle"`` (DG0 index k); ``"n_facets"`` (DG0) if
    ``facet_counts`` (one number per particle) is given; ``"shear_strain"`` (DG0 γ) and
    ``"nonaffine"`` (δu − ε D x in the space of u) if the shear increment ``du`` of strain
    ``eps`` is given (from :func:`shear_increment` at the current state).
    """
    forms = _forms(model)
    fields = {
        "pressure": _dg0(forms, "pressure", forms.cell_averages(forms.pressure)),
        "particle": _dg0(forms, "particle", forms.particle.x.array[: forms.n_owned]),
    }
    if facet_counts is not None:
        counts = np.asarray(facet_counts, dtype=float)
        if counts.shape != (model.packing.n_particles,):
            raise ValueError(
                f"facet_counts needs one value per particle ({model.packing.n_particles}), "
                f"got shape {counts.shape}"
            )
        fields["n_facets"] = _dg0(forms, "n_facets", counts[forms.particle_of_cell])
    if du is not None:
        if eps is None or not eps > 0:
            raise ValueError(f"du needs the strain eps > 0 it was computed with, got {eps}")
        forms.w.x.array[:] = du
        fields["shear_strain"] = _dg0(forms, "shear_strain",
                                      forms.cell_averages(forms.shear) / eps)
        nonaffine = fem.Function(model.V, name="nonaffine")
        affine = eps * model.positions() * D_SHEAR
        nonaffine.x.array[:] = (np.asarray(du).reshape(-1, 2) - affine).ravel()
        fields["nonaffine"] = nonaffine
    return fields
