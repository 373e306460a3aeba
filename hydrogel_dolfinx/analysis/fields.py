"""Local fields of a packing state: per-element pressure and shear response, particle centroids.

With ``F = I + ∇u`` (∇ = ∇_X, dry reference), ``J = det F`` and the current position
``x = X + u``:

    Π         = −tr σ / 2,   J σ = P Fᵀ                  (osmotic pressure, Cauchy)
    γ         = ((∇_x δu)_xx − (∇_x δu)_yy) / (2ε),   ∇_x δu = ∇_X δu F⁻¹
    δu_na     = δu − ε D x,   D = diag(1, −1)           (non-affine part of a shear increment)
    c_k       = ∫_k x J dX / ∫_k J dX                  (current area centroid of particle k)
    δc_k      = ∫_k (δu J + (x − c_k) δJ) dX / ∫_k J dX,   δJ = tr(∇_X δu adj F)

where ``δu`` is the response to the axial shear ``x → (1 + ε) x, y → (1 − ε) y``
(:func:`shear_increment`), so that an affine response gives γ = 1 and δu_na = 0.

Element values are cell averages over the *current* cell, ``f_c = ∫_c f J dX / ∫_c J dX``,
i.e. the L2 projection onto DG0 in the current configuration (DG0 has a diagonal mass matrix,
so no solve is needed). For P1, F is constant per cell and this is the value at any point of
the cell. For P2 the integrals use a degree-4 rule: exact for the area, the centroid, the
centroid increments (δJ is linear in δu) and γ (``J ∇_x δu = ∇_X δu adj F`` is a
polynomial), approximate only for the logarithmic mixing part of Π. All functions reduce
over MPI themselves; arrays returned per particle are the same on every rank.
"""

from __future__ import annotations

import weakref

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from hydrogel_dolfinx import jit
from hydrogel_dolfinx.analysis.shear import PackingStrain, sheared_equilibrium
from hydrogel_dolfinx.geometry import particle_cells
from hydrogel_dolfinx.material import deformation_gradient, kirchhoff_stress

__all__ = ["CENTROID_INCREMENTS", "centroid_increments", "local_fields", "particle_centroids",
           "shear_increment"]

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
        self.area = jit.form(J * q * dx)
        self.pressure = jit.form(-0.5 * ufl.tr(tau) * q * dx)
        self.shear = jit.form(0.5 * (g[0, 0] - g[1, 1]) * q * dx)
        self.moment = jit.form(J * ufl.inner(x, q2) * dx)
        dJ = ufl.tr(g)  # the first variation of J along δu
        self.increment = jit.form(J * ufl.inner(self.w, q2) * dx)
        self.increment_area = jit.form(dJ * q * dx)
        self.increment_moment = jit.form(dJ * ufl.inner(x, q2) * dx)
        self.dry_area = jit.form(q * dx)
        self.dry_moment = jit.form(ufl.inner(x, q2) * dx)
        self.dry_increment = jit.form(ufl.inner(self.w, q2) * dx)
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


def _per_particle_sums(model, forms: _Forms, form, bs: int) -> np.ndarray:
    """Σ_c∈k ∫_c (integrand) per particle, shape (N, bs), every rank."""
    n = model.packing.n_particles
    k = forms.particle_of_cell
    out = np.column_stack([np.bincount(k, w, minlength=n)
                           for w in forms.integrals(form, bs).T])
    return model.comm.allreduce(out, MPI.SUM)


def _per_particle_means(model, forms: _Forms, form, area=None) -> np.ndarray:
    """Σ_c∈k ∫_c v dX / Σ_c∈k ∫_c (J dX, or ``area``) for a vector integrand form."""
    den = _per_particle_sums(model, forms, forms.area if area is None else area, 1)
    return _per_particle_sums(model, forms, form, 2) / den


def particle_centroids(model, dry: bool = False) -> np.ndarray:
    """(N, 2) current centroids c_k = ∫_k x J dX / ∫_k J dX (unwrapped positions); with
    ``dry``, the dry-mass centroids ∫_k x dX / A_dry (the points whose increments
    ``centroid_increments(..., "dry")`` gives)."""
    forms = _forms(model)
    if dry:
        return _per_particle_means(model, forms, forms.dry_moment, forms.dry_area)
    return _per_particle_means(model, forms, forms.moment)


CENTROID_INCREMENTS = ("exact", "j-weighted", "dry")


def centroid_increments(model, du: np.ndarray, definition: str = "exact") -> np.ndarray:
    """(N, 2) centroid increments for the node increment ``du`` (layout of ``u.x.array``).

    ``exact``: the first variation of c_k = ∫ x J / ∫ J (module docstring), so that its
    strain is the derivative of the centroids the package measures. For comparison only:
    ``j-weighted`` ∫ δu J / ∫ J, which drops the ∫ (x − c_k) δJ term (exact for a rigid or
    an isochoric-affine δu), and ``dry`` ∫ δu dX / A_dry, the increment of the dry-mass
    centroid ∫ x dX / A_dry, a different point of the particle.
    """
    if definition not in CENTROID_INCREMENTS:
        raise ValueError(f"definition must be one of {CENTROID_INCREMENTS}, got {definition!r}")
    forms = _forms(model)
    forms.w.x.array[:] = du
    if definition == "dry":
        return _per_particle_means(model, forms, forms.dry_increment, forms.dry_area)
    shift = _per_particle_means(model, forms, forms.increment)
    if definition == "j-weighted":
        return shift
    c = particle_centroids(model)
    area = _per_particle_sums(model, forms, forms.area, 1)
    d_area = _per_particle_sums(model, forms, forms.increment_area, 1)
    d_moment = _per_particle_sums(model, forms, forms.increment_moment, 2)
    return shift + (d_moment - c * d_area) / area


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
