"""Shared test tools: Taylor remainders, and the theoretical bound on how far apart two
solutions of the same problem may be when each is solved only to a residual tolerance."""

import numpy as np
import pytest
import scipy.sparse as sp
from mpi4py import MPI
from scipy.sparse.linalg import eigsh

# a test comparing partitions (or groups of ranks) with a serial run: on one rank both sides
# are the same run, so it runs under mpiexec only (make test-parallel)
needs_ranks = pytest.mark.skipif(MPI.COMM_WORLD.size < 2,
                                 reason="compares a partition with a serial run: mpiexec only")


def taylor_rates(eq, at, direction, hs) -> tuple[np.ndarray, np.ndarray]:
    """Convergence rates of |E(h) − E0 − h g·d| and ‖g(h) − g0 − h H d‖ as h halves.

    ``at(h)`` puts the state at u0 + h d; ``direction`` is a PETSc vector laid out like the
    residual. Both remainders are O(h²) when g = ∇E and H = ∇g: rates ≈ 2.
    """
    at(0.0)
    E0 = eq.energy()
    g0 = eq.assemble_residual().copy()
    Hd = g0.duplicate()
    eq.assemble_hessian().mult(direction, Hd)
    slope = g0.dot(direction)
    rE, rg = [], []
    for h in hs:
        at(h)
        rE.append(abs(eq.energy() - E0 - h * slope))
        g = eq.assemble_residual().copy()
        g.axpy(-1.0, g0)
        g.axpy(-h, Hd)
        rg.append(g.norm())
    rate = [np.log2(np.array(r[:-1]) / np.array(r[1:])) for r in (rE, rg)]
    return rate[0], rate[1]


def taylor_rates_of_array(eq, at, du: np.ndarray, hs=None):
    """:func:`taylor_rates` along ``du``, a dof array laid out like ``u.x.array`` (its owned
    part is the direction); ``hs`` 1/2 … 1/32 by default."""
    hs = 0.5 ** np.arange(1, 6) if hs is None else hs
    direction = eq.assemble_residual().duplicate()
    direction.array[:] = du[: direction.getLocalSize()]
    return taylor_rates(eq, at, direction, hs)


def serial_hessian(eq) -> sp.csr_matrix:
    """The Hessian of a serial Equilibrium at its current state (scipy CSR)."""
    assert eq.comm.size == 1
    A = eq.assemble_hessian()
    indptr, indices, data = A.getValuesCSR()
    A.destroy()
    n = len(indptr) - 1
    return sp.csr_matrix((data, indices, indptr), shape=(n, n))


def rigid_modes(x: np.ndarray, owner: np.ndarray, rotations: bool) -> np.ndarray:
    """Orthonormal columns spanning the rigid motions of each group of nodes ``owner`` at
    positions ``x`` (n, 2), interleaved dofs: translations and, optionally, rotations."""
    cols = []
    for k in np.unique(owner):
        sel = owner == k
        for c in range(2):
            v = np.zeros_like(x)
            v[sel, c] = 1.0
            cols.append(v.ravel())
        if rotations:
            v = np.zeros_like(x)
            d = x[sel] - x[sel].mean(axis=0)
            v[sel] = np.column_stack([-d[:, 1], d[:, 0]])
            cols.append(v.ravel())
    Q, _ = np.linalg.qr(np.column_stack(cols))
    return Q


def lowest_eigenvalue_without(H: sp.csr_matrix, Q: np.ndarray) -> float:
    """Smallest eigenvalue of H beyond the rigid modes ``Q`` (its zero modes): the
    (len(Q) + 1)-th smallest (shift-invert Lanczos just below 0)."""
    k = Q.shape[1] + 1
    scale = abs(H.diagonal()).max()
    values = eigsh(H.tocsc(), k=k, sigma=-1e-6 * scale, which="LM", return_eigenvectors=False)
    values = np.sort(values)
    assert np.all(np.abs(values[:-1]) < 1e-6 * values[-1])  # the rigid modes are zero modes
    return float(values[-1])


def difference_bound(residuals, smallest_eigenvalue: float, factor: float = 2.0) -> float:
    """‖δu_⊥‖₂ ≤ (‖g₁‖ + ‖g₂‖)/λ_⊥ for two states near the same minimum (δg = H δu to first
    order); ``factor`` covers the higher-order terms, which are O(‖δu‖²) ≪ this bound."""
    return factor * float(sum(residuals)) / smallest_eigenvalue


def remove_modes(du: np.ndarray, Q: np.ndarray) -> np.ndarray:
    return du - Q @ (Q.T @ du)


def gathered(V, values: np.ndarray):
    """(dry coordinates, values) of every dof block on every rank, sorted by coordinates."""
    comm = V.mesh.comm
    n = V.dofmap.index_map.size_local
    X = V.tabulate_dof_coordinates()[:n, :2]
    parts = comm.allgather((X, values.reshape(-1, 2)[:n]))
    X = np.concatenate([p[0] for p in parts])
    v = np.concatenate([p[1] for p in parts])
    order = np.lexsort((X[:, 1], X[:, 0]))
    return X[order], v[order]


def global_sum(comm, value):
    return comm.allreduce(value, MPI.SUM)


def squeezed_pair(config, gap: float, steps: int, max_it: int | None = None):
    """Two equal unit disks at (L/4, L/4), (3L/4, 3L/4) of a square cell (a square lattice
    turned by 45°, each touching four images of the other), free-swollen radius apart by
    ``gap``, squeezed isotropically by 3 % ``steps`` times: the model at a converged stable
    minimum and its observables, with the lattice's symmetry checked (isotropic network
    stress, no shear stress, to 5e-3 Π: the mesh's own asymmetry is ≈ 1e-3 Π at h = 0.1 and
    ≈ 1e-4 Π at h = 0.05)."""
    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.packing import Packing

    stretch = np.sqrt(config.j0)
    L = (2 * stretch + gap) * np.sqrt(2)
    box = np.array([L, L])
    packing = Packing(centers=np.array([[0.25, 0.25], [0.75, 0.75]]) * box,
                      radii=np.array([1.0, 1.0]), species=np.array([0, 0]), box=box,
                      stretch=stretch)
    model = PackingModel(config, MPI.COMM_SELF, packing=packing)
    if max_it is not None:
        model.solver.max_it = max_it
    for _ in range(steps):
        model.deform_affine([0.97, 0.97])
        assert model.equilibrate().converged
    assert model.negative_eigenvalues() == 0
    row = model.observables()
    P = row["pressure"]
    assert row["n_contacts"] == 1 and P > 0.5
    assert abs(row["sigma_xx"] - row["sigma_yy"]) < 5e-3 * P
    assert abs(row["sigma_xy"]) < 5e-3 * P
    return model, row
