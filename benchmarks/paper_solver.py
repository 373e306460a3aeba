"""The paper's solver: μ, A and B after a shear step relaxed by gradient descent, stopped
at ‖∇E‖ = 1e-2 … 1e-5, against Newton's converged answer on the same states.

The paper re-equilibrates with plain gradient descent and does not state where it stops.
Two states of a 36-particle packing (NΩ = 1/20, seed 1, coarse mesh: the snapshots at
Π ≈ 4 and ≈ 9 NkT of ``paper_definitions.py``'s run) get the axial shear step
ε = 1e-4 (every node and the cell). From that affine start, gradient descent (lumped-mass
preconditioned, Armijo backtracking, the step grown ×1.5 after each accepted one:
``solvers.gradient_descent``) runs for at most ``--budget`` seconds; each time the residual
first drops below a level, and where descent ends (budget, or no step down to 1e-14 of the
gradient lowers E), the iterate is measured:
μ = Δσ_s/2ε, slip A (of the side means, and of the particle centroids), facet strain B
(between network vertices) and the Delaunay spread (s.d. of the centroid strain / ε) of its
increment δu, and E − E_newton. Newton's sheared equilibrium (‖∇E‖ ≤ 1e-9) is the
reference; the affine start (no relaxation at all) is the first row. Serial only.

    python benchmarks/paper_solver.py [--budget 1500] [--report-only]

Raw results: ``benchmarks/data/paper_solver.json`` (per state and level: wall time,
evaluations, μ, A, B, energy above Newton's); the report is made from it alone.
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np

NAME = "paper_solver"
OUT = harness.OUTPUT / NAME
EPS = 1e-4
LEVELS = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5)
STATES = ("phi_2.100", "phi_2.730")  # Π ≈ 4 and ≈ 9 for NΩ = 1/20


def _source() -> Path:
    import paper_definitions

    return paper_definitions.run_path("1/20", 1)


def _measure(model, u0, box0, du, s0) -> dict:
    """μ, A, B of the increment ``du`` of the shear step (model left at u0 + du)."""
    from hydrogel_dolfinx.analysis.state import analyse_state, summary

    u, box = model.get_state()
    mu = (model.probe.measurement().shear_stress - s0) / (2.0 * EPS)
    model.set_state(u0, box0)
    s = summary(analyse_state(model, EPS, increment=du))
    model.set_state(u, box)
    return {"mu": float(mu), "slip_A": s["slip_A"], "strain_B_vertex": s["strain_B_vertex"],
            "slip_A_centroid": s["slip_A_centroid"], "delaunay_std": s["delaunay_std"],
            "n_fit": s["n_fit"]}


def measure(path: Path, state: Path, budget: float) -> dict:
    import json

    import solvers
    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.shear import PackingStrain
    from hydrogel_dolfinx.model import PackingModel

    with np.load(state) as f:
        row = json.loads(str(f["row"]))
    model = PackingModel.from_run(path, state=state, comm=MPI.COMM_SELF)
    u0, box0 = model.get_state()
    s0 = model.probe.measurement().shear_stress
    strain = PackingStrain(model)
    # Newton: the converged reference
    strain.strain(EPS)
    u_affine, box_s = model.get_state()
    c = solvers.Counted(model)
    result = model.solver.solve()
    if not result.converged:
        raise harness.HarnessError(f"{state}: Newton's sheared state did not converge "
                                   f"(reason {result.reason})")
    newton_wall = c.elapsed()
    e_newton = model.solver.energy()
    newton = _measure(model, u0, box0, model.u.x.array - u0, s0)
    newton.update(wall_s=newton_wall, iterations=result.iterations,
                  residual=result.residual_norm)
    # gradient descent from the affine start
    model.set_state(u_affine, box_s)
    c = solvers.Counted(model)
    rows = []

    def record(level, x):
        model.set_state(x, box_s)
        r = {"level": level, "wall_s": c.elapsed(), "energy_evals": c.n_energy,
             "gradient_evals": c.n_gradient,
             "residual": float(model.solver.assemble_residual().norm()),
             "energy_minus_newton": model.solver.energy() - e_newton}
        r.update(_measure(model, u0, box0, x - u0, s0))
        rows.append(r)
        print(f"  ‖∇E‖ = {r['residual']:.2e} after {r['wall_s']:.0f} s: μ = {r['mu']:.4f}, "
              f"A = {r['slip_A']:.3f}, B = {r['strain_B_vertex']:.3f}, Delaunay s.d. "
              f"{r['delaunay_std']:.3f}", flush=True)

    record(None, u_affine.copy())  # the affine start itself
    x, stop = solvers.gradient_descent(c, u_affine.copy(), min(LEVELS), budget, record,
                                       LEVELS)
    if stop != "converged":
        record("end", x)  # where the budget ran out or the line search stalled
        rows[-1]["stop"] = stop
    model.close()
    return {"phi": float(row["phi"]), "pressure": float(row["pressure"]), "newton": newton,
            "gd": rows, "budget_s": budget}


def run(args) -> None:
    from mpi4py import MPI

    if MPI.COMM_WORLD.size != 1:
        raise harness.HarnessError("benchmarks/paper_solver.py runs serially")
    path = _source()
    missing = [s for s in STATES if not (path / "snapshots" / f"{s}.npz").exists()]
    if missing:
        raise harness.HarnessError(f"{path} has no snapshots {missing}: run "
                                   "benchmarks/paper_definitions.py first")
    data = harness.read_data(NAME, required=False) or {"states": {}}
    for name in STATES:
        if name in data["states"]:
            continue
        print(f"{path.name}/{name} ...", flush=True)
        data["states"][name] = measure(path, path / "snapshots" / f"{name}.npz", args.budget)
        harness.write_data(NAME, data)


def _stop(row: dict, state: dict) -> str:
    """Why descent ended short of the last level (rows written before the reason was kept:
    short of the budget, only the line search can have ended it)."""
    stop = row.get("stop") or ("budget" if row["wall_s"] >= state["budget_s"] else
                               "line search")
    return {"budget": "end of budget", "line search": "line search stalled"}[stop]


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    header = ["state", "stopped at (‖∇E‖ there)", "wall (s)", "∇E evals", "E − E_newton", "μ",
              "μ / μ_newton − 1", "slip A", "slip A, centroids", "facet strain B",
              "Delaunay s.d."]
    rows = []
    for st in data["states"].values():
        nw = st["newton"]
        label = f"Π = {st['pressure']:.2f}, φ = {st['phi']:.3f}"
        for r in st["gd"]:
            level = {None: "affine start", "end": f"stopped: {_stop(r, st)}"}.get(r["level"])
            level = level or f"≤ {r['level']:g}"
            rows.append([label, f"GD {level} ({r['residual']:.1e})", f"{r['wall_s']:.1f}",
                         r["gradient_evals"],
                         f"{r['energy_minus_newton']:.2e}", f"{r['mu']:.4f}",
                         f"{r['mu'] / nw['mu'] - 1:+.1%}", f"{r['slip_A']:.3f}",
                         f"{r['slip_A_centroid']:.3f}", f"{r['strain_B_vertex']:.3f}",
                         f"{r['delaunay_std']:.3f}"])
        rows.append([label, f"Newton ({nw['residual']:.1e})", f"{nw['wall_s']:.1f}",
                     f"{nw['iterations']} Newton its", "0", f"{nw['mu']:.4f}", "0",
                     f"{nw['slip_A']:.3f}",
                     f"{nw['slip_A_centroid']:.3f}", f"{nw['strain_B_vertex']:.3f}",
                     f"{nw['delaunay_std']:.3f}"])
    budget = next(iter(data["states"].values()))["budget_s"]
    lines = [f"36 particles, NΩ = 1/20, seed 1, coarse mesh; shear step ε = {EPS:g}; gradient "
             f"descent budget {budget:g} s per state; machine "
             f"{harness.machines_line(data)}. ‖∇E‖₂ in NkT × dry length; Newton's "
             "row is the converged reference (its μ, A, B are the package's).", "",
             *harness.table(header, rows), ""]
    figure = _figure(data)
    lines += [f"![μ, A, B and the Delaunay spread against the residual where descent "
              f"stopped]({figure.name})", ""]
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force), figure]


def _figure(data: dict) -> Path:
    fig = harness.figure(figsize=(13, 3.6))
    axes = fig.subplots(1, 4)
    for i, st in enumerate(data["states"].values()):
        nw = st["newton"]
        rows = [r for r in st["gd"] if r["level"] is not None]  # the relaxed iterates
        res = [r["residual"] for r in rows]
        for ax, key in zip(axes, ("mu", "slip_A", "strain_B_vertex", "delaunay_std"),
                           strict=True):
            ax.semilogx(res, [r[key] for r in rows], "o-", color=f"C{i}",
                        label=f"GD, Π = {st['pressure']:.1f}")
            ax.axhline(nw[key], color=f"C{i}", ls="--", lw=0.8,
                       label=f"Newton, Π = {st['pressure']:.1f}")
    for ax, label in zip(axes, ("μ / NkT", "slip A", "facet strain B", "Delaunay s.d."),
                         strict=True):
        ax.set(xlabel="‖∇E‖ where descent stopped", ylabel=label)
        ax.invert_xaxis()
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return harness.save_figure(fig, harness.output_dir(NAME) / f"{NAME}.png")


def options(p) -> None:
    p.add_argument("--budget", type=float, default=1500.0,
                   help="wall seconds of gradient descent per state")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
