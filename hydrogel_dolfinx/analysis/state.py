r"""Everything measured on one equilibrium state, gathered for summaries and figures.

:func:`analyse_state` applies the axial shear step ``x → (1 + ε) x, y → (1 − ε) y`` once
(:func:`~hydrogel_dolfinx.fields.shear_increment`, the state is restored afterwards) and
combines the measurements of :mod:`~hydrogel_dolfinx.fields`, :mod:`~hydrogel_dolfinx.facets`
and :mod:`~hydrogel_dolfinx.centroids`:

* surface nodes (ContactItem order, the same on every rank): positions ``x`` and increments
  ``δu``; centroids ``c_k`` and their increments ``δc_k``; the cell increment
  ``δL = ε (Lx, −Ly)``;
* the facet network, facets per particle, facet slip ``ω`` and stretch ``ε_L`` (both divided
  by ε in the properties :attr:`StateAnalysis.slip` / :attr:`StateAnalysis.stretch`), the
  periodic Delaunay strain of the centroids over ε;
* the stretch between network *vertices*, ``ε_L^v`` (:func:`vertex_stretch`) — the facet
  strain of the README's model section, whose network vertices are the triple junctions: each
  vertex is the mean of the ends of all facets meeting there, so it moves with the third
  particle too. ``ε_L`` (``stretch``) follows only the end nodes of the facet's own two
  sides, and misses the third particle pushing into or pulling back from the junction; it is
  kept as a diagnostic (it does not follow cos 2θ, see the README);
* the DG0 fields (rank-local functions) and, gathered, the current cell triangles, cell
  pressure Π_c and shear strain γ_c, and the non-affine increment per unit strain
  ``(δu − ε D x) / ε`` at the owned nodes;
* per particle: area ``A_k = Σ_c A_c`` and mean pressure ``Π_k = Σ_c A_c Π_c / A_k`` over its
  cells ``c`` (current areas), so that ``Σ_k A_k Π_k / Σ_k A_k`` is the network pressure Π of
  :meth:`PackingModel.observables` exactly;
* per facet, pressure *mid-facet* vs *near the junctions*: each side's nodes get the
  arclength fraction ``s ∈ [0, 1]`` along that side; nodes with ``1/3 ≤ s ≤ 2/3`` are the
  middle third, the others the outer thirds. ``Π_mid`` (``Π_end``) is the area-weighted mean
  Π_c over the cells with at least one dof on a middle-third (outer-third) node, either side.

Display frame: particle ``k`` is translated by ``−⌊c_k / L⌋ L`` (as in
:class:`~hydrogel_dolfinx.output.FieldWriter`), which puts its centroid into the cell; the
stored ``display_shift`` is that translation, facet points ``a``, ``b`` move with particle ``k``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI
from numpy.typing import NDArray

from hydrogel_dolfinx.analysis.centroids import delaunay_strain, periodic_delaunay
from hydrogel_dolfinx.analysis.facets import (
    Facet,
    facet_counts,
    facet_kinematics,
    facet_network,
    fit_amplitude,
)
from hydrogel_dolfinx.analysis.fields import (
    _forms,
    centroid_increments,
    local_fields,
    particle_centroids,
    shear_increment,
)
from hydrogel_dolfinx.periodic import minimum_image

__all__ = ["StateAnalysis", "analyse_state", "facet_vertices", "junction_node_stretch",
           "junction_nodes", "pressure_by_facet_count", "summary", "vertex_stretch"]


@dataclass(eq=False)
class StateAnalysis:
    """Result of :func:`analyse_state`; arrays are the same on every rank except ``fields``."""

    eps: float
    n_omega: float
    box: NDArray[np.float64]
    dbox: NDArray[np.float64]
    measurement: dict
    shear_iterations: int
    # surface nodes, gathered in ContactItem order
    x: NDArray[np.float64]
    du: NDArray[np.float64]
    owner: NDArray[np.int64]
    rings: list[NDArray[np.int64]]
    # particles
    centroids: NDArray[np.float64]
    d_centroids: NDArray[np.float64]
    display_shift: NDArray[np.float64]
    species: NDArray[np.int64]
    particle_area: NDArray[np.float64]
    particle_pressure: NDArray[np.float64]
    facet_counts: NDArray[np.int64]
    # facets
    facets: list[Facet]
    kinematics: dict[str, NDArray]
    facet_pressure_mid: NDArray[np.float64]
    facet_pressure_end: NDArray[np.float64]
    facet_area_mid: NDArray[np.float64]  # areas of the cells behind those means
    facet_area_end: NDArray[np.float64]
    # centroid strain
    triangles: NDArray[np.int64]
    images: NDArray[np.int64]
    delaunay: dict
    # cells and nodes, gathered (display frame)
    cell_x: NDArray[np.float64]  # (C, 3, 2) vertices
    cell_particle: NDArray[np.int64]
    cell_area: NDArray[np.float64]
    cell_pressure: NDArray[np.float64]
    cell_shear: NDArray[np.float64]  # γ = shear strain / ε
    node_x: NDArray[np.float64]
    node_particle: NDArray[np.int64]
    node_nonaffine: NDArray[np.float64]  # (δu − ε D x) / ε
    fields: dict = field(repr=False, default_factory=dict)  # DG0 / vector fields, rank-local
    increment: NDArray[np.float64] | None = field(repr=False, default=None)  # δu, rank-local

    @property
    def n_particles(self) -> int:
        return int(self.centroids.shape[0])

    @property
    def slip(self) -> NDArray[np.float64]:
        """ω/ε per facet."""
        return self.kinematics["omega"] / self.eps

    @property
    def stretch(self) -> NDArray[np.float64]:
        """ε_L/ε per facet."""
        return self.kinematics["eps_L"] / self.eps

    @property
    def stretch_vertex(self) -> NDArray[np.float64]:
        """ε_L^v/ε per facet (:func:`vertex_stretch`)."""
        return self.kinematics["eps_L_vertex"] / self.eps

    @property
    def theta(self) -> NDArray[np.float64]:
        return self.kinematics["theta"]

    @property
    def both_junctions(self) -> NDArray[np.bool_]:
        """Facets whose two ends are vertices of the network (the fits use only these)."""
        return self.kinematics["junction"].all(axis=1)


def _gather(comm: MPI.Comm, local: np.ndarray) -> np.ndarray:
    return np.concatenate(comm.allgather(np.ascontiguousarray(local)))


def _side_thirds(x: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """True for the nodes of one facet side in its middle third of arclength."""
    p = x[nodes]
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] == 0.0:
        return np.zeros(nodes.size, dtype=bool)
    s /= s[-1]
    return (s >= 1.0 / 3.0) & (s <= 2.0 / 3.0)


def _facet_pressures(model, x, facets, cell_dofs, area, pressure):
    """(Π_mid, Π_end, A_mid, A_end) per facet (means and the areas of the cells averaged
    over, see the module docstring); reduced over ranks."""
    nf = len(facets)
    label = np.full(x.shape[0], -1, dtype=np.int64)  # 2 f (middle) or 2 f + 1 (outer)
    for f, fac in enumerate(facets):
        for nodes in fac.nodes:
            mid = _side_thirds(x, nodes)
            label[nodes] = 2 * f + np.where(mid, 0, 1)
    surf = model.contact.surface.local_index()[cell_dofs]  # (owned cells, dofs per cell)
    lab = np.where(surf >= 0, label[np.maximum(surf, 0)], -1)
    cell = np.broadcast_to(np.arange(lab.shape[0])[:, None], lab.shape)
    keep = lab >= 0
    # a cell with several nodes of one class counts once for that class
    pairs = np.unique(np.column_stack([cell[keep], lab[keep]]), axis=0).reshape(-1, 2)
    c, lb = pairs[:, 0], pairs[:, 1]
    num = np.bincount(lb, area[c] * pressure[c], minlength=2 * nf)
    den = np.bincount(lb, area[c], minlength=2 * nf)
    num = model.comm.allreduce(num, MPI.SUM)
    den = model.comm.allreduce(den, MPI.SUM)
    mean = np.full(2 * nf, np.nan)
    np.divide(num, den, out=mean, where=den > 0)
    return mean[0::2], mean[1::2], den[0::2], den[1::2]


def facet_vertices(facets: list[Facet], du, box, dbox, rc: float):
    r"""The network vertices at the two ends of every facet and their increments,
    ``(V, δV)`` of shape (facets, 2 ends, 2).

    Facet end ``e`` has the point ``p_e`` (``Facet.a``/``b``) and the increment ``δp_e``, the
    mean of its two end nodes' ``du`` (node images move by ``s · dbox``). At a junction end of
    facet ``(k, l)`` with third particle(s) ``m``, the vertex ``V`` is the mean of ``p_e`` and,
    for every other pair of ``{k, l, m}``, the nearest end (within ``1.5 rc``, at its image
    next to ``p_e``) of a facet of that pair seen by the same particles; ``δV`` is the mean of
    the same ends' increments. An end that is not a junction is its own vertex. Unlike
    ``eps_L`` of :func:`~hydrogel_dolfinx.facets.facet_kinematics`, this sees the third
    particle at a junction advance into the facet or retreat. (Ends are matched per pair, not
    by distance alone: facets can be shorter than the spread of ends at one junction.)
    """
    du = np.asarray(du, dtype=np.float64)
    nf = len(facets)
    p = np.empty((2 * nf, 2))
    d = np.empty((2 * nf, 2))
    keys: list[frozenset | None] = []
    for f, fac in enumerate(facets):
        nk, nl = fac.nodes
        doff = fac.shift * dbox
        d[2 * f] = 0.5 * (du[nk[0]] + du[nl[-1]] + doff)
        d[2 * f + 1] = 0.5 * (du[nk[-1]] + du[nl[0]] + doff)
        p[2 * f], p[2 * f + 1] = fac.a, fac.b
        keys += [frozenset(fac.particles + fac.others[e]) if fac.junction[e] else None
                 for e in (0, 1)]
    pair = [frozenset(facets[i // 2].particles) for i in range(2 * nf)]

    def vertex(i: int) -> tuple[np.ndarray, np.ndarray]:
        if keys[i] is None:
            return p[i], d[i]
        cand = np.array([j for j in range(2 * nf) if keys[j] == keys[i] and pair[j] != pair[i]],
                        dtype=np.int64)
        ps, ds = [p[i]], [d[i]]
        if cand.size:
            s = np.rint((p[i] + minimum_image(p[cand] - p[i], box) - p[cand]) / box)
            dist = np.linalg.norm(p[cand] + s * box - p[i], axis=1)
            for q in {pair[j] for j in cand}:
                mine = np.flatnonzero([pair[j] == q for j in cand])
                best = mine[np.argmin(dist[mine])]
                if dist[best] < 1.5 * rc:
                    ps.append(p[cand[best]] + s[best] * box)
                    ds.append(d[cand[best]] + s[best] * dbox)
        return np.mean(ps, axis=0), np.mean(ds, axis=0)

    ends = [vertex(i) for i in range(2 * nf)]
    V = np.array([e[0] for e in ends]).reshape(nf, 2, 2)
    dV = np.array([e[1] for e in ends]).reshape(nf, 2, 2)
    return V, dV


def vertex_stretch(facets: list[Facet], du, box, dbox, rc: float) -> NDArray[np.float64]:
    r"""Facet stretch between network vertices, ``ε_L^v = t_v·(δV_b − δV_a) / |V_b − V_a|``,
    ``t_v = (V_b − V_a) / |V_b − V_a|``, with the vertices of :func:`facet_vertices`.
    Unlike ``eps_L`` of :func:`~hydrogel_dolfinx.analysis.facets.facet_kinematics`, this sees
    the third particle at a junction advance into the facet or retreat."""
    return _chord_stretch(*facet_vertices(facets, du, box, dbox, rc))


def _chord_stretch(P, dP) -> NDArray[np.float64]:
    """t·(δP_b − δP_a) / |P_b − P_a| per facet for end points ``P`` (facets, 2, 2) and their
    increments ``dP``; NaN for a chord of zero length."""
    chord, dchord = P[:, 1] - P[:, 0], dP[:, 1] - dP[:, 0]
    length2 = np.einsum("fi,fi->f", chord, chord)
    out = np.full(chord.shape[0], np.nan)
    np.divide(np.einsum("fi,fi->f", chord, dchord), length2, out=out, where=length2 > 0)
    return out


def junction_nodes(facets: list[Facet], x, du, owner, box, dbox, rc: float):
    r"""One surface node per network vertex, ``(Y, δY)`` of shape (facets, 2 ends, 2): at
    each end the node nearest the vertex of :func:`facet_vertices` among the nodes of the
    particles that meet there (the facet's two and, at a junction, the third), at its image
    next to the vertex, with its increment (``s · dbox`` for an image shifted by ``s``).
    Every facet ending at a vertex then uses the same node there, as a network whose vertices
    are surface nodes at the triple junctions would."""
    x = np.asarray(x, dtype=np.float64)
    du = np.asarray(du, dtype=np.float64)
    owner = np.asarray(owner)
    V, _ = facet_vertices(facets, du, box, dbox, rc)
    Y, dY = np.empty((len(facets), 2, 2)), np.empty((len(facets), 2, 2))
    for f, fac in enumerate(facets):
        for e in (0, 1):
            near = set(fac.particles) | (set(fac.others[e]) if fac.junction[e] else set())
            cand = np.flatnonzero(np.isin(owner, list(near)))
            rel = minimum_image(x[cand] - V[f, e], box)
            i = int(np.argmin(np.einsum("ij,ij->i", rel, rel)))
            Y[f, e] = V[f, e] + rel[i]
            dY[f, e] = du[cand[i]] + np.rint((Y[f, e] - x[cand[i]]) / box) * dbox
    return Y, dY


def junction_node_stretch(facets: list[Facet], x, du, owner, box, dbox, rc: float
                          ) -> NDArray[np.float64]:
    r"""Facet stretch between the single nodes of :func:`junction_nodes`,
    ``t_Y·(δY_b − δY_a) / |Y_b − Y_a|``."""
    return _chord_stretch(*junction_nodes(facets, x, du, owner, box, dbox, rc))


def analyse_state(model, eps: float = 1e-4, increment: np.ndarray | None = None
                  ) -> StateAnalysis:
    """Analyse the current (equilibrium) state of ``model``; collective over ``model.comm``.

    The state (``u`` and the cell) is unchanged afterwards. Raises RuntimeError if the sheared
    state does not converge. ``increment``: the response δu to the shear step ε (layout of
    ``u.x.array``) found otherwise, e.g. by another solver, instead of Newton's
    (``shear_iterations`` is then 0).
    """
    comm = model.comm
    surface = model.contact.surface
    n = model.packing.n_particles
    box = model.box.copy()
    dbox = eps * box * np.array([1.0, -1.0])
    measurement = model.observables()
    x = surface.positions(model.u)
    c = particle_centroids(model)
    display_shift = -np.floor(c / box) * box

    partner, reach = model.contact.facet_partners()
    facets = facet_network(x, surface.owner, surface.rings, partner, box, reach)
    counts = facet_counts(facets, n)

    # per-cell integrals of the unsheared state; DG0 dof q ↔ cell, owned dofs first
    forms = _forms(model)
    n_cells = model.mesh.topology.index_map(model.mesh.topology.dim).size_local
    qdof = forms.Q.dofmap.list[:n_cells, 0]
    area_q = forms.integrals(forms.area)[:, 0]
    pint_q = forms.integrals(forms.pressure)[:, 0]
    particle_q = forms.particle_of_cell
    p_area = comm.allreduce(np.bincount(particle_q, area_q, minlength=n), MPI.SUM)
    p_pint = comm.allreduce(np.bincount(particle_q, pint_q, minlength=n), MPI.SUM)
    cell_dofs = model.V.dofmap.list[:n_cells]
    area_c, pressure_c = area_q[qdof], pint_q[qdof] / area_q[qdof]
    p_mid, p_end, a_mid, a_end = _facet_pressures(model, x, facets, cell_dofs, area_c, pressure_c)

    if increment is None:
        du_full, result = shear_increment(model, eps)
        iterations = int(result.iterations)
    else:
        du_full, iterations = np.asarray(increment, dtype=np.float64), 0
    du = surface.gather(du_full.reshape(-1, 2)[surface.blocks])
    dc = centroid_increments(model, du_full)
    kin = facet_kinematics(facets, x, du, c, dc, box, dbox)
    kin["eps_L_vertex"] = vertex_stretch(facets, du, box, dbox, reach)
    tri, img = periodic_delaunay(c, box)
    strain = delaunay_strain(c, dc, box, eps, tri, img, dbox)
    fields = local_fields(model, du_full, eps, counts)

    display = _display_geometry(model, fields, qdof, particle_q[qdof], cell_dofs, area_c,
                                display_shift, eps)
    return StateAnalysis(
        eps=float(eps),
        n_omega=float(model.config.n_omega),
        box=box,
        dbox=dbox,
        measurement=measurement,
        shear_iterations=iterations,
        x=x,
        du=du,
        owner=np.asarray(surface.owner, dtype=np.int64),
        rings=surface.rings,
        centroids=c,
        d_centroids=dc,
        display_shift=display_shift,
        species=np.asarray(model.packing.species, dtype=np.int64),
        particle_area=p_area,
        particle_pressure=p_pint / p_area,
        facet_counts=counts,
        facets=facets,
        kinematics=kin,
        facet_pressure_mid=p_mid,
        facet_pressure_end=p_end,
        facet_area_mid=a_mid,
        facet_area_end=a_end,
        triangles=tri,
        images=img,
        delaunay=strain,
        fields=fields,
        increment=du_full,
        **display,
    )


def _display_geometry(model, fields, qdof, cell_particle, cell_dofs, area_c, display_shift,
                      eps) -> dict:
    """Cells and nodes gathered in the display frame (vertices are the first three dofs of a
    Lagrange cell), with their pressure, shear strain and non-affine increment per ε."""
    comm = model.comm
    pos = model.positions()
    cell_particle = cell_particle.astype(np.int64)
    cell_x = pos[cell_dofs[:, :3]] + display_shift[cell_particle][:, None, :]
    n_own = model.V.dofmap.index_map.size_local
    node_particle = model.particle_of_dof[:n_own]
    nonaffine = fields["nonaffine"].x.array.reshape(-1, 2)[:n_own] / eps
    return {
        "cell_x": _gather(comm, cell_x),
        "cell_particle": _gather(comm, cell_particle),
        "cell_area": _gather(comm, area_c),
        "cell_pressure": _gather(comm, fields["pressure"].x.array[qdof]),
        "cell_shear": _gather(comm, fields["shear_strain"].x.array[qdof]),
        "node_x": _gather(comm, pos[:n_own] + display_shift[node_particle]),
        "node_particle": _gather(comm, node_particle.astype(np.int64)),
        "node_nonaffine": _gather(comm, nonaffine),
    }


def pressure_by_facet_count(a: StateAnalysis) -> dict[int, tuple[float, float, int]]:
    """``{n_facets: (mean Π_k, std Π_k, number of particles)}`` over particles."""
    out = {}
    for m in np.unique(a.facet_counts):
        p = a.particle_pressure[a.facet_counts == m]
        out[int(m)] = (float(p.mean()), float(p.std()), int(p.size))
    return out


def summary(a: StateAnalysis) -> dict[str, float]:
    """Scalar results of one state (plain floats and ints).

    * ``slip_A`` ± ``slip_A_ci`` and ``strain_B`` ± ``strain_B_ci``: least-squares amplitudes of
      ω/ε = A sin 2θ and ε_L/ε = B cos 2θ with 95 % intervals, over the ``n_fit`` facets whose
      two ends are junctions; ``strain_B_vertex`` ± ``_ci`` the same for ε_L^v;
      ``slip_A_centroid`` the slip amplitude of the particle centroids (``omega_centroid``);
    * ``delaunay_*``: plain mean/std/min/max of the centroid strain over ε and its
      area-weighted mean (= 1 by construction, the cell strain) and std;
    * ``shear_strain_mean`` / ``_std``: area-weighted mean and std of the cell shear strain γ;
    * ``pressure_small`` / ``_large``: mean of Π_k over the particles of each species;
      ``pressure_particles``: Σ A_k Π_k / Σ A_k (= ``pressure``);
    * ``pressure_facets_slope`` / ``_intercept`` / ``_r``: least-squares line Π_k = a + b n_k in
      the facet count n_k and the correlation coefficient (NaN if all n_k are equal);
    * ``pressure_mid`` / ``pressure_junction``: area-weighted Π over all mid-facet / outer-third
      cells of the junction facets, ``pressure_mid_over_junction`` their ratio and
      ``pressure_mid_over_junction_mean`` the mean over those facets of Π_mid/Π_end.
    """
    nan = float("nan")
    fit = a.both_junctions
    A, A_ci, n_fit = fit_amplitude(a.theta[fit], a.slip[fit], "sin")
    Ac, _, _ = fit_amplitude(a.theta[fit], a.kinematics["omega_centroid"][fit] / a.eps, "sin")
    B, B_ci, _ = fit_amplitude(a.theta[fit], a.stretch[fit], "cos")
    Bv, Bv_ci, _ = fit_amplitude(a.theta[fit], a.stretch_vertex[fit], "cos")
    d = a.delaunay
    s = d["strain"]
    area = a.cell_area
    g_mean = float(area @ a.cell_shear / area.sum())
    p, nfac = a.particle_pressure, a.facet_counts.astype(float)
    slope = intercept = r = nan
    if np.ptp(nfac) > 0:
        slope, intercept = (float(v) for v in np.polyfit(nfac, p, 1))
        r = float(np.corrcoef(nfac, p)[0, 1])

    def species_mean(sp: int) -> float:
        sel = a.species == sp
        return float(p[sel].mean()) if sel.any() else nan

    mid, end = a.facet_pressure_mid[fit], a.facet_pressure_end[fit]
    ok = np.isfinite(mid) & np.isfinite(end)
    w_mid, w_end = a.facet_area_mid[fit][ok], a.facet_area_end[fit][ok]
    # pooled over facets with their cell areas (a cell at a corner may count for two facets)
    pooled_mid = float(w_mid @ mid[ok] / w_mid.sum()) if ok.any() else nan
    pooled_end = float(w_end @ end[ok] / w_end.sum()) if ok.any() else nan
    return {
        "phi": float(a.measurement["phi"]),
        "pressure": float(a.measurement["pressure"]),
        "n_particles": a.n_particles,
        "n_facets": len(a.facets),
        "n_fit": int(n_fit),
        "slip_A": A,
        "slip_A_ci": A_ci,
        "slip_A_centroid": Ac,
        "strain_B": B,
        "strain_B_ci": B_ci,
        "strain_B_vertex": Bv,
        "strain_B_vertex_ci": Bv_ci,
        "delaunay_mean": float(d["mean"]),
        "delaunay_std": float(d["std"]),
        "delaunay_min": float(s.min()),
        "delaunay_max": float(s.max()),
        "delaunay_mean_area": float(d["mean_area"]),
        "delaunay_std_area": float(d["std_area"]),
        "shear_strain_mean": g_mean,
        "shear_strain_std": float(np.sqrt(area @ (a.cell_shear - g_mean) ** 2 / area.sum())),
        "pressure_small": species_mean(0),
        "pressure_large": species_mean(1),
        "pressure_particles": float(a.particle_area @ p / a.particle_area.sum()),
        "pressure_facets_slope": slope,
        "pressure_facets_intercept": intercept,
        "pressure_facets_r": r,
        "pressure_mid": pooled_mid,
        "pressure_junction": pooled_end,
        "pressure_mid_over_junction": pooled_mid / pooled_end if ok.any() else nan,
        "pressure_mid_over_junction_mean": (float(np.mean(mid[ok] / end[ok]))
                                            if ok.any() else nan),
    }
