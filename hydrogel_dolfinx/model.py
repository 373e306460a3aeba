"""A periodic packing of Flory–Rehner particles: mesh, state, energy, contact and measurements.

Data flow: :class:`PackingConfig` (validated numbers) → :func:`~packing.bidisperse_grid`
(sites, species) → :func:`~geometry.build_packing_mesh` (dry disks, one tag per particle) →
:class:`PackingModel` (displacement ``u`` from the dry mesh, the periodic cell ``box``, the
energy ``∫ W dX + contact``) → :meth:`PackingModel.equilibrate` / :meth:`PackingModel.observables`.

The parameters (:class:`~hydrogel_dolfinx.config.PackingConfig`) live in a light module of
their own, so the command line can validate them without importing DOLFINx.
"""

from __future__ import annotations

import numpy as np
from dolfinx import fem
from mpi4py import MPI
from scipy.spatial import cKDTree

from hydrogel_dolfinx.analysis.measure import StateProbe
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.contact.node_pair_item import ContactItem
from hydrogel_dolfinx.geometry import (
    build_packing_mesh,
    core_cells,
    mesh_statistics,
    particle_cells,
)
from hydrogel_dolfinx.material import deformation_gradient, flory_rehner_energy
from hydrogel_dolfinx.monolith import osmotic_pressure
from hydrogel_dolfinx.packing import Packing, bidisperse_grid, check_separated
from hydrogel_dolfinx.parameters import ParameterError
from hydrogel_dolfinx.solver import linalg
from hydrogel_dolfinx.solver.domain import JacobianDomain, energy_measure
from hydrogel_dolfinx.solver.linalg import ZERO_MODE_SHIFT
from hydrogel_dolfinx.solver.minimiser import Equilibrium, SolveResult

__all__ = ["PackingConfig", "PackingModel"]


class PackingModel:
    """Mesh, state and solver of one packing; the periodic cell is ``box = (Lx, Ly)``."""

    def __init__(self, config: PackingConfig, comm: MPI.Comm = MPI.COMM_WORLD, *,
                 packing: Packing | None = None):
        self.config = config
        self.comm = comm
        law = config.contact_law
        if packing is None:
            packing = bidisperse_grid(
                config.n,
                seed=config.seed,
                j0=config.j0,
                ratio=config.ratio,
                clearance=config.clearance * law.rc,
                jitter=config.jitter * law.rc,
            )
        # swollen disks must not overlap (a gap below the node-pair cut-off is allowed; the
        # barrier must start inactive, so no surface crosses another as it swells)
        if config.barrier_contact:
            try:
                check_separated(packing.centers, packing.swollen_radii, packing.box,
                                min_gap=config.barrier_width)
            except ValueError as err:
                raise ParameterError(
                    "barrier_width", f"barrier_width d̂ = {config.barrier_width:g} is larger "
                    f"than the gaps of the initial packing allow ({err})") from None
        else:
            check_separated(packing.centers, packing.swollen_radii, packing.box, min_gap=0.0)
        self.packing = packing
        self.core_cell_count = 0
        self.cores = {k: config.core_radius * float(packing.radii[k])
                      for k in config.core_particles}
        self.mesh_data = build_packing_mesh(
            self.packing,
            surface_spacing=config.surface_spacing,
            interior_spacing=config.interior_spacing,
            comm=comm,
            cores=self.cores,
        )
        mesh = self.mesh_data.mesh
        self.mesh = mesh
        self.V = fem.functionspace(mesh, ("Lagrange", config.degree, (2,)))
        self.u = fem.Function(self.V, name="displacement")
        self.X = self.V.tabulate_dof_coordinates()[:, :2].copy()
        self.box = np.array(self.packing.box, dtype=float)
        self.particle_of_dof = self._particle_of_dofs()
        self.reset_to_free_swelling()

        # UFL coefficients of the material (DG0 functions when some particles have a core)
        self.materials = n_omega, chi, j0 = self._materials()
        dx = energy_measure(mesh, config.degree)
        energy = flory_rehner_energy(deformation_gradient(self.u), n_omega, chi) * dx
        self.contact = self._contact_item()
        self.domain = JacobianDomain(self.u)
        self.solver = Equilibrium(
            self.u, energy, items=[self.domain, self.contact], atol=config.atol,
            max_it=config.newton_iterations, polish=config.polish,
            correction=config.correction, roundoff=config.roundoff,
            cut_search=config.cut_search)
        self.probe = StateProbe(self.u, n_omega, chi, j0, dx=dx, domain=self.domain)
        self.law = law
        self.solver.refresh()  # the items see the free-swollen state, not the dry mesh

    def _contact_item(self):
        n = self.packing.n_particles
        if self.config.barrier_contact:
            from hydrogel_dolfinx.contact.barrier_item import BarrierItem

            return BarrierItem(self.V, self.mesh_data, n, self.config.barrier_law, self.box,
                               smooth=self.config.contact == "smooth-barrier")
        return ContactItem(self.V, self.mesh_data, n, self.config.contact_law, self.box)

    def _materials(self):
        """(NΩ, χ, J0) as constants, or as DG0 functions when some particles have a core."""
        config, mesh = self.config, self.mesh
        chi = fem.Constant(mesh, float(config.chi))
        if not self.cores:
            return fem.Constant(mesh, float(config.n_omega)), chi, config.j0
        Q = fem.functionspace(mesh, ("DG", 0))
        n_omega, j0 = fem.Function(Q, name="n_omega"), fem.Function(Q, name="j0")
        n_omega.x.array[:] = config.n_omega
        j0.x.array[:] = config.j0
        core = Q.dofmap.list[core_cells(self.mesh_data, self.packing, self.cores), 0]
        n_omega.x.array[core] = config.core_n_omega
        j0.x.array[core] = config.core_j0
        self.core_cell_count = int(self.comm.allreduce(int(np.sum(
            core < Q.dofmap.index_map.size_local)), MPI.SUM))
        if self.core_cell_count == 0:
            raise RuntimeError("core_particles are set but no mesh cell lies in a core")
        return n_omega, chi, j0

    def close(self, release: bool = True) -> None:
        """Free the solver's PETSc objects (the model is unusable afterwards): the SNES
        callbacks would otherwise keep the model, its mesh and communicator alive.
        ``release``: also free what Python has dropped (collective: pass False where an
        exception may have reached one rank only, which a collective would hang)."""
        self.solver.close()
        if release:
            linalg.release_garbage(*self.solver.comms)

    # -- state -------------------------------------------------------------------------------
    def _particle_of_dofs(self) -> np.ndarray:
        """Particle index of each local dof block (particles share no nodes)."""
        owner = np.full(self.X.shape[0], -1, dtype=np.int64)
        for k in range(self.packing.n_particles):
            cells = particle_cells(self.mesh_data, k)
            owner[np.unique(self.V.dofmap.list[cells].ravel())] = k
        return owner

    def reset_to_free_swelling(self) -> None:
        """u = (√J0 − 1)(X − c_k) on particle k: the exact free-swelling state of a disk."""
        c = self.packing.centers[self.particle_of_dof]
        u = (self.packing.stretch - 1.0) * (self.X - c)
        self.u.x.array[:] = u.ravel()
        self.u.x.scatter_forward()

    def place_free_swollen(self, centers, box) -> None:
        """Free-swollen particles (undeformed circles) translated to ``centers`` in ``box``."""
        c_dry = self.packing.centers[self.particle_of_dof]
        c_new = np.asarray(centers, dtype=float)[self.particle_of_dof]
        u = (self.packing.stretch - 1.0) * (self.X - c_dry) + (c_new - c_dry)
        self.set_state(u.ravel(), box)

    @property
    def contact_length(self) -> float:
        """The length scale of the contact model (R, or d̂ for the barrier): the scale of a
        safe trial move."""
        if self.config.barrier_contact:
            return self.config.barrier_width
        return self.law.R

    def contact_disk_radii(self) -> np.ndarray:
        """Radii of the swollen particles plus half the contact range (rc, or d̂): such disks
        touch where the contact starts to act (the rigid-disk stage of
        :mod:`hydrogel_dolfinx.jamming`)."""
        reach = self.config.barrier_width if self.config.barrier_contact else self.law.rc
        return self.packing.stretch * self.packing.radii + 0.5 * reach

    def jamming_overlap(self, requested: float) -> float:
        """The mean overlap (fraction of σ) of the jammed disks where the FE stage starts: as
        requested for node pairs; for the barrier at most a fifth of d̂ (in length), so that
        even pairs several times the mean overlap leave the gel surfaces apart."""
        if not self.config.barrier_contact:
            return requested
        sigma = 2.0 * float(np.mean(self.contact_disk_radii()))
        return min(requested, 0.2 * self.config.barrier_width / sigma)

    def positions(self) -> np.ndarray:
        """Current positions x = X + u of the local dof blocks."""
        return self.X + self.u.x.array.reshape(-1, 2)

    def deform_affine(self, G) -> None:
        """x → G x for every node and the cell (G diagonal: the cell stays rectangular)."""
        G = np.asarray(G, dtype=float)
        if G.shape == (2,):
            G = np.diag(G)
        if abs(G[0, 1]) > 0 or abs(G[1, 0]) > 0:
            raise ValueError("only diagonal cell deformations are supported (rectangular cell)")
        x = self.positions() @ G.T
        self.u.x.array[:] = (x - self.X).ravel()
        self.u.x.scatter_forward()
        self.box = np.diag(G) * self.box
        self.contact.set_box(self.box)
        self.solver.refresh()

    def set_state(self, u_values: np.ndarray, box) -> None:
        self.u.x.array[:] = u_values
        self.u.x.scatter_forward()
        self.box = np.array(box, dtype=float)
        self.contact.set_box(self.box)
        self.solver.refresh()

    def get_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.u.x.array.copy(), self.box.copy()

    # -- solve and measure -------------------------------------------------------------------
    def equilibrate(self) -> SolveResult:
        self.contact.set_box(self.box)
        return self.solver.solve()

    def negative_eigenvalues(self, shift: float = ZERO_MODE_SHIFT) -> int:
        """Negative pivots of LDLᵀ of H + shift·M: a tiny mass-weighted shift lifts the
        rigid-body zero modes (rattlers, global translation) so only true instabilities
        count."""
        return self.solver.state_factor(shift).inertia()[0]

    def observables(self) -> dict:
        """Network stress, φ, energies and contact statistics of the current state."""
        m = self.probe.measurement()
        cell_area = float(np.prod(self.box))
        pressure = m.pressure
        j_mean = self.config.j0 / m.phi
        return {
            "phi": m.phi,
            "pressure": pressure,
            "pressure_monolith": float(osmotic_pressure(j_mean, self.config.n_omega,
                                                        self.config.chi)),
            "sigma_xx": float(m.stress[0, 0]),
            "sigma_yy": float(m.stress[1, 1]),
            "sigma_xy": float(0.5 * (m.stress[0, 1] + m.stress[1, 0])),
            "box_length": float(self.box[0]),
            "energy_elastic": m.energy_elastic,
            "energy_contact": self.contact.energy(),
            "pressure_contact": float(-0.5 * np.trace(self.contact.stress()) / m.gel_area),
            "skin_fraction": 1.0 - m.gel_area / cell_area,
            "gel_area": m.gel_area,
            "min_J": m.min_J,
            "max_stretch_ratio": m.max_stretch_ratio,
            "n_contacts": len(self.contact.contacts()),
            **self.contact.summary(),
        }

    def statistics(self) -> dict:
        stats = mesh_statistics(self.mesh_data, self.packing)
        stats["dofs"] = int(self.V.dofmap.index_map.size_global * 2)
        stats["surface_nodes"] = int(self.contact.n_nodes)
        stats["core_cells"] = self.core_cell_count
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in stats.items()}

    # -- partition-independent state on disk -------------------------------------------------
    def gather_state(self) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """(dry dof coordinates, u) of all dofs on rank 0, sorted by coordinates."""
        n_own = self.V.dofmap.index_map.size_local
        parts = self.comm.gather(
            (self.X[:n_own], self.u.x.array.reshape(-1, 2)[:n_own]), root=0
        )
        if self.comm.rank != 0:
            return None, None
        X = np.concatenate([p[0] for p in parts])
        u = np.concatenate([p[1] for p in parts])
        order = np.lexsort((X[:, 1], X[:, 0]))
        return X[order], u[order]

    def scatter_state(self, X: np.ndarray, u: np.ndarray, box) -> None:
        """Inverse of :meth:`gather_state` (every rank passes the full arrays)."""
        dist, idx = cKDTree(X).query(self.X)
        bad = self.comm.allreduce(float(dist.max(initial=0.0)), MPI.MAX)
        if bad > 1e-9:
            raise ValueError(
                f"saved state does not match this mesh (node offset {bad:.3g}): was it written "
                "with other mesh parameters?"
            )
        self.set_state(u[idx].ravel(), box)

    def load_state(self, path) -> None:
        """Set the state saved in a checkpoint or snapshot ``.npz`` (any rank count)."""
        data = None
        if self.comm.rank == 0:
            with np.load(path) as f:
                data = (f["X"], f["u"], f["box"])
        self.scatter_state(*self.comm.bcast(data, root=0))

    @classmethod
    def from_run(cls, run_dir, state=None, comm: MPI.Comm = MPI.COMM_WORLD) -> PackingModel:
        """The model of a run directory (parameters from its ``run.json``) at its checkpoint,
        or at ``state`` (a path, e.g. ``run_dir/snapshots/phi_1.500.npz``)."""
        import json
        from pathlib import Path

        run_dir = Path(run_dir)
        params = json.loads((run_dir / "run.json").read_text())["parameters"]["config"]
        model = cls(PackingConfig.from_dict(params), comm)
        model.load_state(run_dir / "checkpoint.npz" if state is None else state)
        return model
