"""Discretisation error at a fixed packing: one configuration carried to every mesh.

Compressing each mesh on its own (``resolution.py``) takes each through its own
rearrangements, so at a given Π the contact networks differ and μ of one packing moves by a
few % for that reason alone. Here the packing is held fixed instead: the equilibrium of the
finest mesh (h = 0.05, R = 6h; N = 16, NΩ = 1/133, seeds 1–12, at Π ≈ 2 and ≈ 6 NkT) is
carried to every other mesh and re-equilibrated there in the same cell:

* per particle, the current position x(X) of the fine mesh is interpolated (piecewise
  linear over the particle's dry nodes, nearest node just outside the fine polygon) at the
  other mesh's dry nodes, shifted by the difference of the two dry centres;
* the result is only the starting point: the mesh then finds its own equilibrium. The skin
  (R = 6h) is thicker on coarser meshes, so in the same cell they would sit at a higher Π;
  the cell is therefore rescaled (secant on ln L, each point an equilibrium) until Π equals
  the source's to 1e-4, and all quantities are compared at equal Π, like the paper's μ(Π);
* the final state is checked converged, with no negative Hessian eigenvalue and the same
  contact network (pairs of touching particles) as the source; one that rearranged is
  flagged.

Variants: h = 0.15, 0.1, 0.07, 0.05 (P1, graded), P2 at h = 0.1, uniform interior at h = 0.1.
Errors are against h = 0.05 and against the Richardson limit of h = 0.1, 0.07, 0.05 (the
observed order from the ratio of successive differences). μ is the linear-response modulus
(one Hessian solve; the strain step is also reported). Cost: the wall time of the
re-equilibration plus μ, and dofs.

    python benchmarks/fixed_packing.py [--seeds 1-12] [--workers 2]
    python benchmarks/fixed_packing.py --report-only | --redo-failed

Raw results: ``benchmarks/data/fixed_packing.json`` (variants already there are kept: the run
resumes); the report and figure are made from it alone.
"""

from __future__ import annotations

import harness

NAME = "fixed_packing"
OUT = harness.OUTPUT / NAME
N_SIDE, N_OMEGA = 4, 1 / 133
SOURCE_H = 0.05
TARGET = 6.0
VARIANTS = {  # name -> (h, degree, interior spacing)
    "h0.15": (0.15, 1, None), "h0.10": (0.10, 1, None), "h0.07": (0.07, 1, None),
    "h0.05": (0.05, 1, None), "P2_h0.10": (0.10, 2, None), "uniform_h0.10": (0.10, 1, 0.10),
}
REFERENCE = "h0.05"
SERIES = ("h0.10", "h0.07", "h0.05")
P2_BUDGET = 100  # P2: the carried state folds a surface element (benchmarks/savings.py)


def source_run(seed: int):
    from hydrogel_dolfinx.protocols.ensemble import launch

    path = launch(OUT / "sources", N_SIDE, "1/133", seed, TARGET, name=f"h0.05_seed{seed}",
                  extra=["--surface-spacing", str(SOURCE_H), "--contact-range", "6",
                         "--snapshots", str(harness.LOW_PHI)])
    harness.check_runs([path])
    return path


def seed_results(seed: int, done: dict, redo_failed: bool = False) -> dict:
    """The entries ``seed<seed>_<level>``: ``done``'s, plus every variant missing there
    (and, with ``redo_failed``, every one that did not converge)."""
    from hydrogel_dolfinx.config import PackingConfig

    out = {}
    for key, entry, source in harness.source_states(source_run(seed), seed, done, out):
        for name, _ in harness.pending(key, entry, VARIANTS, redo_failed):
            h, degree, interior = VARIANTS[name]
            cfg = PackingConfig(n=N_SIDE, seed=seed, n_omega=N_OMEGA, surface_spacing=h,
                                contact_range=6.0, degree=degree, interior_spacing=interior)
            entry["variants"][name] = harness.measure_carried(
                source, cfg, harness.RELAX_BUDGET if degree == 1 else P2_BUDGET)
    return out


def run(args) -> None:
    from mpi4py import MPI

    from hydrogel_dolfinx.cli import parse_seeds

    if MPI.COMM_WORLD.size != 1:
        raise harness.HarnessError("benchmarks/fixed_packing.py runs serially")
    data = harness.read_data(NAME, required=False) or {"states": {}}

    def save(states):
        harness.write_data(NAME, {**data, "states": states})

    harness.run_seeds(parse_seeds(args.seeds), data["states"], save, source_run,
                      seed_results, args.redo_failed, args.workers)


def report(args) -> list:
    data = harness.read_data(NAME)
    states = harness.by_seed(data["states"])
    lines = [f"N = 16, NΩ = 1/133, R = 6h, the h = 0.05 equilibrium carried to every mesh; "
             f"machine {data['machine']['node']}. Error columns: relative to h = 0.05 and to "
             "the Richardson limit of h = 0.1, 0.07, 0.05 (μ: linear response).", "",
             "### Every state: μ against h = 0.05", "",
             *harness.error_summary(states, VARIANTS, REFERENCE), ""]
    h = [VARIANTS[n][0] for n in SERIES]
    for key, entry in states.items():
        lines += harness.state_lines(key, entry, REFERENCE, SERIES, h)
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force), figure(states)]


def figure(states: dict):
    """μ error against h and against cost, one line per state (P2 and uniform apart)."""
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    fig = harness.figure(figsize=(10, 4))
    ax1, ax2 = fig.subplots(1, 2)
    for key, entry in states.items():
        v = entry["variants"]
        ref = harness.num(v[REFERENCE].get("mu_linear"))
        names = [n for n in ("h0.15", "h0.10", "h0.07") if "mu_linear" in v[n]]
        err = [abs(v[n]["mu_linear"] / ref - 1) for n in names]
        cost = [v[n]["relax_s"] + v[n]["mu_linear_s"] for n in names]
        line, = ax1.loglog([VARIANTS[n][0] for n in names], err, "o-",
                           label=key.replace("_", ", "))
        ax2.loglog(cost, err, "o-", color=line.get_color())
        for n, marker in (("P2_h0.10", "s"), ("uniform_h0.10", "^")):
            if "mu_linear" in v[n]:
                e = abs(v[n]["mu_linear"] / ref - 1)
                ax1.loglog([VARIANTS[n][0]], [e], marker, color=line.get_color(), mfc="none")
                ax2.loglog([v[n]["relax_s"] + v[n]["mu_linear_s"]], [e], marker,
                           color=line.get_color(), mfc="none")
    for ax in (ax1, ax2):
        ax.axhline(0.02, color="0.5", lw=0.8, ls="--")
        ax.axhline(0.005, color="0.5", lw=0.8, ls=":")
        ax.set_ylabel("|μ / μ(h = 0.05) − 1|")
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax1.set_xticks([0.07, 0.1, 0.15])
    ax1.set_xlabel("surface spacing h (R = 6h)")
    ax2.set_xlabel("wall s: equilibria at the source's Π + μ (linear response)")
    ax1.legend(fontsize=8, title="○ P1 graded, □ P2, △ uniform", title_fontsize=8)
    fig.tight_layout()
    return harness.save_figure(fig, OUT / f"{NAME}.png", dpi=120)


def options(p) -> None:
    p.add_argument("--seeds", default="1-12", help="range a-b or comma list")
    p.add_argument("--redo-failed", action="store_true",
                   help="rerun only the variants that did not converge in the saved results")
    p.add_argument("--workers", type=int, default=1, help="seeds at a time (processes)")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
