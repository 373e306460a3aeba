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
  ``benchmarks/resolution.py`` (runs ``h0.10`` and ``uniform_h0.10``, seed 1), if present.

    python benchmarks/savings.py [--report-only]
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
from dolfinx import fem
from mpi4py import MPI
from scipy.spatial import cKDTree

from hydrogel_dolfinx import neighbors
from hydrogel_dolfinx.analysis.shear import PackingStrain, shear_modulus_linear, shear_modulus_step
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.contact import node_pair as contact
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

OUT = Path("benchmarks/output/savings")
CONFIG = PackingConfig(n=4, seed=1, n_omega=1 / 133, surface_spacing=0.1)  # coarse, R = 6h
PRESSURE = 4.0
REPEATS = 5
P2_BUDGET = 100  # Newton iterations to relax the P1 state in P2 (P1 → P2 is a small change)


def _best_time(fn, repeats: int = REPEATS) -> tuple[float, object]:
    best, value = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - t0)
    return best, value


def contact_nodes(model: PackingModel) -> dict:
    """One contact evaluation over the surface nodes against one over every node."""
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
            "time_s": [t_surf, t_all], "energy": [e_surf, e_all],
            "relative_energy_added": (e_all - e_surf) / e_surf}


def neighbour_reuse(model: PackingModel, delta: float = 0.01) -> dict:
    """One equilibrium after a compression step, reusing the list (skin R/2) and rebuilding
    it at every evaluation (same skin, so the same step limits)."""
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
            raise RuntimeError(f"neighbour_reuse/{name}: solve not converged ({result.reason})")
        out[name] = {"wall_s": wall, "iterations": result.iterations, "energy": result.energy,
                     "rebuilds": model.contact.rebuilds - rebuilds,
                     "u": model.u.x.array.copy()}
    model.set_state(u0, box0)
    du = np.max(np.abs(out["reuse"].pop("u") - out["rebuild"].pop("u")))
    out["max_state_difference"] = float(du)
    return out


def shear_routes(model: PackingModel) -> dict:
    target = PackingStrain(model)
    t_lin, lin = _best_time(lambda: shear_modulus_linear(target), repeats=3)
    t_step, step = _best_time(lambda: shear_modulus_step(target, 1e-4), repeats=1)
    return {"time_s": [t_lin, t_step], "mu": [lin.mu, step.mu],
            "relative_difference": abs(lin.mu - step.mu) / abs(step.mu)}


def p1_vs_p2(model: PackingModel) -> dict:
    """The P1 equilibrium interpolated to P2 on the same mesh, then re-equilibrated."""
    import dataclasses

    config2 = dataclasses.replace(model.config, degree=2)
    model2 = PackingModel(config2, MPI.COMM_SELF, packing=model.packing)
    # exact: P1 ⊂ P2 on the same triangles; dofs matched by their (identical) coordinates
    V2_on_1 = fem.functionspace(model.mesh, ("Lagrange", 2, (2,)))
    u2_on_1 = fem.Function(V2_on_1)
    u2_on_1.interpolate(model.u)
    dist, idx = cKDTree(V2_on_1.tabulate_dof_coordinates()[:, :2]).query(model2.X)
    if dist.max() > 1e-10:
        raise RuntimeError(f"P2 meshes differ (dof offset {dist.max():.3g})")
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
           "p2_residual": result.residual_norm, "p2_min_J": model2.solver.min_J(),
           "p2_min_J_nodes": model2.solver._min_J_nodes()}
    if not result.converged:  # reported as it is: no P2 numbers from an unconverged state
        return out
    m1, m2 = model.observables(), model2.observables()
    t_mu1, mu1 = _best_time(lambda: shear_modulus_linear(PackingStrain(model)).mu, 1)
    t_mu2, mu2 = _best_time(lambda: shear_modulus_linear(PackingStrain(model2)).mu, 1)
    out.update(pressure=[m1["pressure"], m2["pressure"]], phi=[m1["phi"], m2["phi"]],
               mu_linear=[mu1, mu2], mu_time_s=[t_mu1, t_mu2])
    return out


def graded_vs_uniform() -> dict | None:
    path = Path("benchmarks/output/resolution/resolution.json")
    if not path.exists():
        return None
    runs = json.loads(path.read_text())
    graded, uniform = runs.get("h0.10_seed1"), runs.get("uniform_h0.10_seed1")
    if not graded or not uniform:
        return None
    return {"dofs": [graded["dofs"], uniform["dofs"]],
            "wall_s": [graded["wall_s"], uniform["wall_s"]],
            "work": [graded["work"], uniform["work"]],
            "mu": {p: [graded[p]["mu_step"], uniform[p]["mu_step"]] for p in ("2.0", "6.0")}}


def report(results: dict) -> Path:
    c, n, s, p, g = (results[k] for k in ("contact", "neighbours", "shear", "p2", "uniform"))
    lines = [
        f"N = 16, NΩ = 1/133, seed 1, Π ≈ {PRESSURE:g} NkT, h = 0.1 (coarse); machine "
        f"{platform.node()}. Times are the best of {REPEATS} (one evaluation) or one run "
        "(solves).", "",
        "| saving | the package | the alternative | ratio (time) | error of the saving |",
        "|---|---|---|---|---|",
        f"| contact over surface nodes | {c['nodes'][0]} nodes, {c['candidate_pairs'][0]} "
        f"candidate pairs, {c['time_s'][0] * 1e3:.1f} ms | all {c['nodes'][1]} nodes, "
        f"{c['candidate_pairs'][1]} pairs, {c['time_s'][1] * 1e3:.1f} ms | "
        f"{c['time_s'][1] / c['time_s'][0]:.1f} | interior nodes would add "
        f"{c['relative_energy_added']:.2e} of the contact energy "
        f"({c['active_pairs'][1] - c['active_pairs'][0]} more pairs in range) |",
        f"| neighbour-list reuse | {n['reuse']['wall_s']:.2f} s, {n['reuse']['iterations']} "
        f"its, {n['reuse']['rebuilds']} rebuilds | {n['rebuild']['wall_s']:.2f} s, "
        f"{n['rebuild']['iterations']} its, {n['rebuild']['rebuilds']} rebuilds | "
        f"{n['rebuild']['wall_s'] / n['reuse']['wall_s']:.2f} | none: same state to "
        f"{n['max_state_difference']:.1e} |",
        f"| linear-response μ | {s['time_s'][0]:.2f} s, μ = {s['mu'][0]:.4f} | strain step "
        f"ε = 1e-4: {s['time_s'][1]:.2f} s, μ = {s['mu'][1]:.4f} | "
        f"{s['time_s'][1] / s['time_s'][0]:.1f} | {s['relative_difference']:.1e} |",
    ]
    if not p["p2_converged"]:
        lines.append(
            f"| P1 | {p['dofs'][0]} dofs | P2: {p['dofs'][1]} dofs; relaxing the P1 state did "
            f"not converge in {p['p2_relax_iterations']} its ({p['p2_relax_s']:.0f} s): "
            f"‖∇E‖ = {p['p2_residual']:.2e}, min J at the quadrature points "
            f"{p['p2_min_J']:.3f}, at the P2 nodes {p['p2_min_J_nodes']:.1e} | — | "
            + ("no P2 state: an element folds at a P2 node (J → 0 there) |"
               if p["p2_min_J_nodes"] < 1e-3 else "no P2 state |"))
    else:
        lines.append(
        f"| P1 | {p['dofs'][0]} dofs, μ = {p['mu_linear'][0]:.4f}, Π = {p['pressure'][0]:.4f}, "
        f"μ in {p['mu_time_s'][0]:.2f} s | P2: {p['dofs'][1]} dofs, μ = {p['mu_linear'][1]:.4f}, "
        f"Π = {p['pressure'][1]:.4f}, μ in {p['mu_time_s'][1]:.2f} s; relaxing the P1 state "
        f"took {p['p2_relax_iterations']} its, {p['p2_relax_s']:.1f} s | "
        f"{p['mu_time_s'][1] / p['mu_time_s'][0]:.1f} (μ) | "
        f"μ {abs(p['mu_linear'][0] / p['mu_linear'][1] - 1):.1%}, "
        f"Π {abs(p['pressure'][0] / p['pressure'][1] - 1):.1%} (P1 against P2) |")
    if g is not None:
        dmu = [abs(a / b - 1) for a, b in g["mu"].values()]
        lines.append(
            f"| graded mesh | {g['dofs'][0]} dofs, {g['work'][0]:.3g} dof·its | uniform: "
            f"{g['dofs'][1]} dofs, {g['work'][1]:.3g} dof·its | {g['work'][1] / g['work'][0]:.2f} "
            f"(work) | μ {dmu[0]:.1%} at Π = 2, {dmu[1]:.1%} at Π = 6 (graded against "
            "uniform, one compression each) |")
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "savings.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args(argv)
    if MPI.COMM_WORLD.size != 1:
        raise SystemExit("benchmarks/savings.py runs serially")
    data = OUT / "savings.json"
    if not a.report_only:
        state = OUT / "state"
        control = CompressionControl(target_pressure=PRESSURE, shear_eps=None)
        compress(CONFIG, control, state, resume=(state / "checkpoint.npz").exists(),
                 comm=MPI.COMM_SELF, progress=False)
        model = PackingModel.from_run(state, comm=MPI.COMM_SELF)
        if not model.equilibrate().converged:
            raise RuntimeError("the saved state is not an equilibrium")
        results = {"contact": contact_nodes(model), "shear": shear_routes(model),
                   "p2": p1_vs_p2(model), "neighbours": neighbour_reuse(model),
                   "uniform": graded_vs_uniform()}
        OUT.mkdir(parents=True, exist_ok=True)
        data.write_text(json.dumps(results, indent=1, default=float))
    print(report(json.loads(data.read_text())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
