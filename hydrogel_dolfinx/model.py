"""A periodic packing of Flory–Rehner particles: mesh, state, energy, contact and measurements.

Data flow: :class:`PackingConfig` (validated numbers) → :func:`~packing.bidisperse_grid`
(sites, species) → :func:`~geometry.build_packing_mesh` (dry disks, one tag per particle) →
:class:`PackingModel` (displacement ``u`` from the dry mesh, the periodic cell ``box``, the
energy ``∫ W dX + contact``) → :meth:`PackingModel.equilibrate` / :meth:`PackingModel.measure`.

Contact parameters are tied to the dry surface spacing ``h`` so one number sets the resolution:
``R = contact_range · h``, ``rc = cutoff · R``, ``V0 = contact_strength · NkT · h²`` (an energy
per unit thickness: NkT is an energy per dry area). With ``V0 ∝ h²`` the force per unit length
of a facet at a given gap does not depend on ``h``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import dolfinx_solver  # noqa: F401
import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from scipy.spatial import cKDTree

from .contact import ContactLaw
from .contact_item import ContactItem
from .geometry import build_packing_mesh, mesh_statistics
from .material import deformation_gradient, flory_rehner_energy
from .measure import StateProbe
from .monolith import free_swelling_ratio, osmotic_pressure, validate_material
from .packing import bidisperse_grid
from .solver import Equilibrium, SolveResult

__all__ = ["PackingConfig", "PackingModel"]


@dataclass(frozen=True)
class PackingConfig:
    """Every number that defines a packing simulation (units: NkT = 1, small dry radius 1)."""

    n: int = 4  # particles per side, N = n²
    seed: int = 1
    n_omega: float = 1 / 133
    chi: float = 0.0
    ratio: float = 1.4  # dry radius ratio large/small
    surface_spacing: float = 0.1  # dry surface node spacing h
    interior_spacing: float | None = None  # default: geometry's graded choice
    degree: int = 1  # P1 or P2 displacement
    contact_range: float = 6.0  # R / h
    contact_strength: float = 1.0  # V0 / (NkT h²)
    contact_exponent: float = 12.0  # a
    cutoff: float = 1.5  # rc / R
    clearance: float = 3.0  # initial gap between swollen grid neighbours, in units of rc
    jitter: float = 0.25  # random site displacement, in units of rc (breaks grid symmetry)
    atol: float = 1e-9  # ‖∇E‖₂ accepted as equilibrium

    def __post_init__(self):
        self.validate()

    # -- derived ---------------------------------------------------------------------------
    @property
    def j0(self) -> float:
        return free_swelling_ratio(self.n_omega, self.chi)

    @property
    def contact_law(self) -> ContactLaw:
        h = self.surface_spacing
        R = self.contact_range * h
        return ContactLaw(
            V0=self.contact_strength * h * h, R=R, a=self.contact_exponent, rc=self.cutoff * R
        )

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self) -> None:
        """Clear errors naming the parameter, before any mesh is built."""
        if int(self.n) != self.n or self.n < 2:
            raise ValueError(f"n must be an integer >= 2, got {self.n!r}")
        validate_material(self.n_omega, self.chi, 2)
        if self.degree not in (1, 2):
            raise ValueError(f"degree must be 1 or 2, got {self.degree!r}")
        if not self.surface_spacing > 0:
            raise ValueError(f"surface_spacing must be > 0, got {self.surface_spacing!r}")
        for name in ("contact_range", "contact_strength", "contact_exponent", "clearance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not self.cutoff > 1.0:
            raise ValueError(f"cutoff (rc/R) must be > 1, got {self.cutoff!r}")
        if not 0 <= self.jitter <= 0.25 * self.clearance:
            raise ValueError(
                f"jitter must lie in [0, clearance/4] = [0, {0.25 * self.clearance}], "
                f"got {self.jitter!r}"
            )
        if not self.atol > 0:
            raise ValueError(f"atol must be > 0, got {self.atol!r}")
        stretch = np.sqrt(self.j0)
        h, R = self.surface_spacing, self.contact_range * self.surface_spacing
        rc = self.cutoff * R
        # nodes of one surface must not slip between the swollen nodes of another
        if R <= stretch * h:
            raise ValueError(
                f"contact_range R/h = {self.contact_range} is too short: R = {R:.3g} must exceed "
                f"the swollen surface spacing sqrt(J0)·h = {stretch * h:.3g}"
            )
        # the skin (≈ R) must stay a small part of the smallest swollen particle
        if rc > 0.5 * stretch:
            raise ValueError(
                f"mesh too coarse for the contact range: surface_spacing h = {h:g} gives a "
                f"contact cut-off rc = {rc:.3g} > half the swollen small radius "
                f"({0.5 * stretch:.3g}); use surface_spacing <= "
                f"{0.5 * stretch / (self.cutoff * self.contact_range):.3g}"
            )


class PackingModel:
    """Mesh, state and solver of one packing; the periodic cell is ``box = (Lx, Ly)``."""

    def __init__(self, config: PackingConfig, comm: MPI.Comm = MPI.COMM_WORLD):
        self.config = config
        self.comm = comm
        law = config.contact_law
        self.packing = bidisperse_grid(
            config.n,
            seed=config.seed,
            j0=config.j0,
            ratio=config.ratio,
            clearance=config.clearance * law.rc,
            jitter=config.jitter * law.rc,
        )
        self.mesh_data = build_packing_mesh(
            self.packing,
            surface_spacing=config.surface_spacing,
            interior_spacing=config.interior_spacing,
            comm=comm,
        )
        mesh = self.mesh_data.mesh
        self.mesh = mesh
        self.V = fem.functionspace(mesh, ("Lagrange", config.degree, (2,)))
        self.u = fem.Function(self.V, name="displacement")
        self.X = self.V.tabulate_dof_coordinates()[:, :2].copy()
        self.box = np.array(self.packing.box, dtype=float)
        self.particle_of_dof = self._particle_of_dofs()
        self.reset_to_free_swelling()

        n_omega = fem.Constant(mesh, float(config.n_omega))
        chi = fem.Constant(mesh, float(config.chi))
        energy = flory_rehner_energy(deformation_gradient(self.u), n_omega, chi) * ufl.dx
        self.contact = ContactItem(
            self.V, self.mesh_data.facet_tags, self.packing.n_particles, law, self.box
        )
        self.solver = Equilibrium(self.u, energy, items=[self.contact], atol=config.atol)
        self.probe = StateProbe(self.u, n_omega, chi, config.j0)
        self.law = law

    # -- state -------------------------------------------------------------------------------
    def _particle_of_dofs(self) -> np.ndarray:
        """Particle index of each local dof block (particles share no nodes)."""
        owner = np.full(self.X.shape[0], -1, dtype=np.int64)
        tags = self.mesh_data.cell_tags
        for k in range(self.packing.n_particles):
            cells = tags.find(k + 1)
            owner[np.unique(self.V.dofmap.list[cells].ravel())] = k
        return owner

    def reset_to_free_swelling(self) -> None:
        """u = (√J0 − 1)(X − c_k) on particle k: the exact free-swelling state of a disk."""
        c = self.packing.centers[self.particle_of_dof]
        u = (self.packing.stretch - 1.0) * (self.X - c)
        self.u.x.array[:] = u.ravel()
        self.u.x.scatter_forward()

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

    def negative_eigenvalues(self, shift: float = 1e-8) -> int:
        """Negative pivots of LDLᵀ of H + shift·M: a tiny mass-weighted shift lifts the
        rigid-body zero modes (rattlers, global translation) so only true instabilities
        count."""
        return self.solver.inertia(shift=shift)[0]

    def measure(self) -> dict:
        """Network stress, φ, energies and contact statistics of the current state."""
        m = self.probe.measure()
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
            "skin_fraction": 1.0 - m.gel_area / cell_area,
            "gel_area": m.gel_area,
            "min_J": m.min_J,
            "n_contacts": len(self.contact.contacts()),
            "n_node_pairs": int(len(self.contact.active_pairs())),
            "min_pair_distance_over_R": self.contact.min_distance() / self.law.R,
        }

    def statistics(self) -> dict:
        stats = mesh_statistics(self.mesh_data, self.packing)
        stats["dofs"] = int(self.V.dofmap.index_map.size_global * 2)
        stats["surface_nodes"] = int(self.contact.n_nodes)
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
