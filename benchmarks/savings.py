"""What each modelling saving buys, in time and in error, on one equilibrium state.

N = 16, NΩ = 1/133, seed 1, compressed to Π ≈ 4 NkT on the coarse mesh (h = 0.1, R = 6h; its
own state folder, resumable). Each row sets the package's choice against the full
alternative on that same state:

* **contact over surface nodes** vs over every node: one contact evaluation (positions, pair
  list, energy, gradient, Hessian) with each node set, the candidate pairs, and the contact
  energy the interior nodes would add at this state (their share of the model error);
* **neighbour-list reuse** (skin R/2, rebuilt when a node has moved skin/2) vs a rebuild at
  every evaluation (same skin, hence the same step limits): one equilibrium after a
  compression step δ = 0.01 from this state, from the same start; the list with a skin is
  complete, so both reach the same state;
* **linear-response μ** (one solve with the Hessian) vs the strain-step μ (ε = 1e-4, two
  equilibria) at this state;
* **P1 vs P2** on the same mesh, packing and cell: the P1 state interpolated exactly to P2 and
  re-equilibrated; Π and μ (linear response) of both;
* **graded vs uniform mesh** (interior spacing = surface spacing): quoted from
  ``benchmarks/data/resolution.json`` (runs ``h0.10`` and ``uniform_h0.10``, seed 1), if
  present (else the figures already stored are kept).

    python benchmarks/savings.py [--report-only]

Raw results: ``benchmarks/data/savings.json``; the report is made from it alone.
"""

from __future__ import annotations

import time

import harness
import numpy as np

NAME = "savings"
OUT = harness.OUTPUT / NAME
PRESSURE = 4.0
REPEATS = 5
P2_BUDGET = 100  # Newton iterations to relax the P1 state in P2 (P1 → P2 is a small change)


def config():
    from hydrogel_dolfinx.config import PackingConfig

    return PackingConfig(n=4, seed=1, n_omega=1 / 133, surface_spacing=0.1)  # coarse, R = 6h


def _best_time(fn, repeats: int = REPEATS) -> tuple[float, object]:
    best, value = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - t0)
    return best, value


def contact_nodes(model) -> dict:
    """One contact evaluation over the surface nodes against one over every node."""
    from hydrogel_dolfinx import neighbors
    from hydrogel_dolfinx.contact import node_pair as contact

    law, box = model.law, model.box
    X = model.V.tabulate_dof_coordinates()[:, :2]
    x_all = X + model.u.x.array.reshape(-1, 2)
    owner_all = model.particle_of_dof
    item = model.contact
    x_surf, owner_surf = item.x, item.owner

    def evaluate(x, owner):
        nl = neighbors.allocate(x, owner, box, law.rc, item.skin)
        e = contact.energy(law, x, nl.pairs, box)
        contact.gradient(law, x, nl.pairs, box)
        contact.hessian_csr(law, x, nl.pairs, box)
        active = contact.pair_distances(x, nl.pairs, box) < law.rc
        return e, int(nl.n_pairs), int(np.sum(active))

    t_surf, (e_surf, pairs_surf, active_surf) = _best_time(lambda: evaluate(x_surf, owner_surf))
    t_all, (e_all, pairs_all, active_all) = _best_time(lambda: evaluate(x_all, owner_all))
    return {"nodes": [int(x_surf.shape[0]), int(x_all.shape[0])],
            "candidate_pairs": [pairs_surf, pairs_all], "active_pairs": [active_surf, active_all],
            "active_pairs_added": active_all - active_surf,
            "time_s": [t_surf, t_all], "energy": [e_surf, e_all],
            "relative_energy_added": (e_all - e_surf) / e_surf}


def neighbour_reuse(model, delta: float = 0.01) -> dict:
    """One equilibrium after a compression step, reusing the list (skin R/2) and rebuilding
    it at every evaluation (same skin, so the same step limits)."""
    from hydrogel_dolfinx import neighbors

    u0, box0 = model.get_state()
    out = {}
    for name, always in (("reuse", False), ("rebuild", True)):
        model.set_state(u0, box0)
        model.deform_affine([np.exp(-delta)] * 2)
        rebuilds = model.contact.rebuilds
        check = neighbors.needs_rebuild
        if always:
            neighbors.needs_rebuild = lambda *args: True
        try:
            t0 = time.perf_counter()
            result = model.equilibrate()
            wall = time.perf_counter() - t0
        finally:
            neighbors.needs_rebuild = check
        if not result.converged:
            raise harness.HarnessError(
                f"neighbour_reuse/{name}: solve not converged ({result.reason})")
        out[name] = {"wall_s": wall, "iterations": result.iterations, "energy": result.energy,
                     "rebuilds": model.contact.rebuilds - rebuilds,
                     "u": model.u.x.array.copy()}
    model.set_state(u0, box0)
    du = np.max(np.abs(out["reuse"].pop("u") - out["rebuild"].pop("u")))
    out["max_state_difference"] = float(du)
    return out


def shear_routes(model) -> dict:
    from hydrogel_dolfinx.analysis.shear import (
        PackingStrain,
        shear_modulus_linear,
        shear_modulus_step,
    )

    target = PackingStrain(model)
    t_lin, lin = _best_time(lambda: shear_modulus_linear(target), repeats=3)
    t_step, step = _best_time(lambda: shear_modulus_step(target, 1e-4), repeats=1)
    return {"time_s": [t_lin, t_step], "mu": [lin.mu, step.mu],
            "relative_difference": abs(lin.mu - step.mu) / abs(step.mu)}


def p1_vs_p2(model) -> dict:
    """The P1 equilibrium interpolated to P2 on the same mesh, then re-equilibrated."""
    import dataclasses

    from dolfinx import fem
    from mpi4py import MPI
    from scipy.spatial import cKDTree

    from hydrogel_dolfinx.analysis.shear import PackingStrain, shear_modulus_linear
    from hydrogel_dolfinx.model import PackingModel

    config2 = dataclasses.replace(model.config, degree=2)
    model2 = PackingModel(config2, MPI.COMM_SELF, packing=model.packing)
    # exact: P1 ⊂ P2 on the same triangles; dofs matched by their (identical) coordinates
    V2_on_1 = fem.functionspace(model.mesh, ("Lagrange", 2, (2,)))
    u2_on_1 = fem.Function(V2_on_1)
    u2_on_1.interpolate(model.u)
    dist, idx = cKDTree(V2_on_1.tabulate_dof_coordinates()[:, :2]).query(model2.X)
    if dist.max() > 1e-10:
        raise harness.HarnessError(f"P2 meshes differ (dof offset {dist.max():.3g})")
    u2 = u2_on_1.x.array.reshape(-1, 2)[idx].ravel()
    model2.set_state(u2, model.box)
    model2.solver.max_it = P2_BUDGET
    t0 = time.perf_counter()
    result = model2.equilibrate()
    wall2 = time.perf_counter() - t0
    out = {"dofs": [int(model.V.dofmap.index_map.size_global * 2),
                    int(model2.V.dofmap.index_map.size_global * 2)],
           "surface_nodes": [int(model.contact.n_nodes), int(model2.contact.n_nodes)],
           "p2_relax_s": wall2, "p2_relax_iterations": result.iterations,
           "p2_converged": bool(result.converged), "p2_reason": int(result.reason),
           "p2_residual": result.residual_norm, "p2_min_J": model2.domain.min_J(),
           "p2_min_J_nodes": model2.domain.min_J_nodes()}
    if not result.converged:  # reported as it is: no P2 numbers from an unconverged state
        return out
    m1, m2 = model.observables(), model2.observables()
    t_mu1, mu1 = _best_time(lambda: shear_modulus_linear(PackingStrain(model)).mu, 1)
    t_mu2, mu2 = _best_time(lambda: shear_modulus_linear(PackingStrain(model2)).mu, 1)
    out.update(pressure=[m1["pressure"], m2["pressure"]], phi=[m1["phi"], m2["phi"]],
               mu_linear=[mu1, mu2], mu_time_s=[t_mu1, t_mu2])
    return out


def graded_vs_uniform() -> dict | None:
    """The graded and the uniform h = 0.1 compression of seed 1 (``resolution.py``)."""
    data = harness.read_data("resolution", required=False)
    runs = (data or {}).get("runs", {})
    graded, uniform = runs.get("h0.10_seed1"), runs.get("uniform_h0.10_seed1")
    if not graded or not uniform:
        return None
    return {"dofs": [graded["dofs"], uniform["dofs"]],
            "wall_s": [graded["wall_s"], uniform["wall_s"]],
            "work": [graded["work"], uniform["work"]],
            "mu": {p: [graded["at"][p]["mu_step"], uniform["at"][p]["mu_step"]]
                   for p in ("2.0", "6.0")}}


def run(args) -> None:
    from mpi4py import MPI

    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

    if MPI.COMM_WORLD.size != 1:
        raise harness.HarnessError("benchmarks/savings.py runs serially")
    state = harness.output_dir(NAME) / "state"
    control = CompressionControl(target_pressure=PRESSURE, shear_eps=None)
    compress(config(), control, state, resume=(state / "checkpoint.npz").exists(),
             comm=MPI.COMM_SELF, progress=False)
    model = PackingModel.from_run(state, comm=MPI.COMM_SELF)
    if not model.equilibrate().converged:
        raise harness.HarnessError("the saved state is not an equilibrium")
    old = harness.read_data(NAME, required=False) or {}
    harness.write_data(NAME, {
        "pressure": PRESSURE, "repeats": REPEATS, "contact": contact_nodes(model),
        "shear": shear_routes(model), "p2": p1_vs_p2(model),
        "neighbours": neighbour_reuse(model),
        "uniform": graded_vs_uniform() or old.get("uniform")})


def _p2_row(p: dict) -> list:
    if not p["p2_converged"]:
        return ["P1", f"{p['dofs'][0]} dofs",
                f"P2: {p['dofs'][1]} dofs; relaxing the P1 state did not converge in "
                f"{p['p2_relax_iterations']} its ({p['p2_relax_s']:.0f} s): ‖∇E‖ = "
                f"{p['p2_residual']:.2e}, min J at the quadrature points {p['p2_min_J']:.3f}, "
                f"at the P2 nodes {p['p2_min_J_nodes']:.1e}", "—",
                "no P2 state: an element folds at a P2 node (J → 0 there)"
                if p["p2_min_J_nodes"] < 1e-3 else "no P2 state"]
    mu, P, t = p["mu_linear"], p["pressure"], p["mu_time_s"]
    return ["P1", f"{p['dofs'][0]} dofs, μ = {mu[0]:.4f}, Π = {P[0]:.4f}, μ in {t[0]:.2f} s",
            f"P2: {p['dofs'][1]} dofs, μ = {mu[1]:.4f}, Π = {P[1]:.4f}, μ in {t[1]:.2f} s; "
            f"relaxing the P1 state took {p['p2_relax_iterations']} its, "
            f"{p['p2_relax_s']:.1f} s", f"{t[1] / t[0]:.1f} (μ)",
            f"μ {abs(mu[0] / mu[1] - 1):.1%}, Π {abs(P[0] / P[1] - 1):.1%} (P1 against P2)"]


def report(args) -> list:
    data = harness.read_data(NAME)
    c, n, s, g = (data[k] for k in ("contact", "neighbours", "shear", "uniform"))
    reuse, rebuild = n["reuse"], n["rebuild"]
    rows = [["contact over surface nodes",
             f"{c['nodes'][0]} nodes, {c['candidate_pairs'][0]} candidate pairs, "
             f"{c['time_s'][0] * 1e3:.1f} ms", f"all {c['nodes'][1]} nodes, "
             f"{c['candidate_pairs'][1]} pairs, {c['time_s'][1] * 1e3:.1f} ms",
             f"{c['time_s'][1] / c['time_s'][0]:.1f}",
             f"interior nodes would add {c['relative_energy_added']:.2e} of the contact energy "
             f"({c['active_pairs_added']} more pairs in range)"],
            ["neighbour-list reuse", f"{reuse['wall_s']:.2f} s, {reuse['iterations']} its, "
             f"{reuse['rebuilds']} rebuilds", f"{rebuild['wall_s']:.2f} s, "
             f"{rebuild['iterations']} its, {rebuild['rebuilds']} rebuilds",
             f"{rebuild['wall_s'] / reuse['wall_s']:.2f}",
             f"none: same state to {n['max_state_difference']:.1e}"],
            ["linear-response μ", f"{s['time_s'][0]:.2f} s, μ = {s['mu'][0]:.4f}",
             f"strain step ε = 1e-4: {s['time_s'][1]:.2f} s, μ = {s['mu'][1]:.4f}",
             f"{s['time_s'][1] / s['time_s'][0]:.1f}", f"{s['relative_difference']:.1e}"],
            _p2_row(data["p2"])]
    if g is not None:
        dmu = [abs(a / b - 1) for a, b in g["mu"].values()]
        rows.append(["graded mesh", f"{g['dofs'][0]} dofs, {g['work'][0]:.3g} dof·its",
                     f"uniform: {g['dofs'][1]} dofs, {g['work'][1]:.3g} dof·its",
                     f"{g['work'][1] / g['work'][0]:.2f} (work)",
                     f"μ {dmu[0]:.1%} at Π = 2, {dmu[1]:.1%} at Π = 6 (graded against "
                     "uniform, one compression each)"])
    lines = [f"N = 16, NΩ = 1/133, seed 1, Π ≈ {data['pressure']:g} NkT, h = 0.1 (coarse); "
             f"machine {data['machine']['node']}. Times are the best of {data['repeats']} (one "
             "evaluation) or one run (solves).", "",
             *harness.table(["saving", "the package", "the alternative", "ratio (time)",
                             "error of the saving"], rows)]
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force)]


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report))
