"""Discretisation error at a fixed contact law: R held at 0.6 while the surface is refined.

With ``R = 6h`` (``fixed_packing.py``, ``resolution_ensemble.py``) every mesh carries its
own contact skin, so refining h changes the model as well as its discretisation and μ is not
monotone in h. Here the contact law is the package's for every mesh — ``R = 0.6``,
``rc = 1.5 R``, ``V0 = NkT s²`` (so the force per facet length at a given gap is the same) —
and only the node spacing changes: h = 0.1 (R/h = 6, ``coarse``), 0.07 (``default``), 0.05
(``fine``), 0.035 and 0.025 (R/h = 24). The limit h → 0 is then one well-defined continuum
model.

Each state (N = 16, NΩ = 1/133, seeds 1–12, at φ = 1.73 (Π ≈ 2) and at the end of the
compression (Π ≈ 6)) is an equilibrium of the coarse mesh, carried to each finer mesh and
re-equilibrated there at the same Π (:func:`harness.measure_carried`: cell rescaled
until Π matches to 1e-4; network, stability and tangency checked). Every mesh, h = 0.1
itself included, starts from the carried state expanded by 0.5 % in L, so its relax time
(equilibria back to the source's Π) is the like-for-like cost of one compression step.
Errors are against h = 0.025, and each state also gets the Richardson limit of h = 0.05,
0.035, 0.025. A mesh that does not converge from the h = 0.1 state within the budget is
redone (``--redo-failed``) from the next coarser mesh's equilibrium; its cost is then left
out of the cost columns.

    python benchmarks/fixed_range.py [--seeds 1-12] [--workers 2] [--report-only]
    python benchmarks/fixed_range.py --seeds 8,9,10,12 --redo-failed

Raw results: ``benchmarks/data/fixed_range.json`` (meshes already there are kept: the run
resumes); the report and figure are made from it alone.
"""

from __future__ import annotations

import harness
import numpy as np

NAME = "fixed_range"
OUT = harness.OUTPUT / NAME
N_SIDE, N_OMEGA, TARGET = 4, 1 / 133, 6.0
RANGE = 0.6  # R of every mesh: the package's contact range
SOURCE_H = 0.1  # the states are equilibria of this mesh (R/h = 6)
MESHES = {"h0.10": 0.10, "h0.07": 0.07, "h0.05": 0.05, "h0.035": 0.035, "h0.025": 0.025}
REFERENCE = "h0.025"
SERIES = ("h0.05", "h0.035", "h0.025")  # spacing ratios 1.43, 1.40
STRETCH = 0.005  # ln L: every mesh relaxes from 0.5 % expansion (the cost of one step)


def _h(name: str) -> str:
    return f"h = {MESHES[name]:g}"


def source_run(seed: int):
    from hydrogel_dolfinx.protocols.ensemble import launch

    path = launch(OUT / "sources", N_SIDE, "1/133", seed, TARGET, name=f"h0.10_seed{seed}",
                  extra=["--surface-spacing", str(SOURCE_H), "--contact-range", "6",
                         "--snapshots", str(harness.LOW_PHI)])
    harness.check_runs([path])
    return path


def seed_results(seed: int, done: dict, redo_failed: bool = False) -> dict:
    """The entries ``seed<seed>_<level>``: ``done``'s, plus every mesh missing there."""
    from hydrogel_dolfinx.config import PackingConfig

    def config(h: float):
        return PackingConfig(n=N_SIDE, seed=seed, n_omega=N_OMEGA, surface_spacing=h,
                             contact_range=RANGE / h)

    out = {}
    for key, entry, source in harness.source_states(source_run(seed), seed, done, out):
        for name, old in harness.pending(key, entry, MESHES, redo_failed):
            start, came_from = source, None
            if old is not None:  # failed from the h = 0.1 state: start from the next mesh up
                came_from = list(MESHES)[list(MESHES).index(name) - 1]
                kept = []
                if not harness.measure_carried(source, config(MESHES[came_from]),
                                               harness.RELAX_BUDGET, STRETCH,
                                               keep=kept)["converged"]:
                    continue
                start = kept[0]
            entry["variants"][name] = harness.measure_carried(start, config(MESHES[name]),
                                                      harness.RELAX_BUDGET, STRETCH)
            if came_from is not None:
                entry["variants"][name]["carried_from"] = came_from
    return out


def run(args) -> None:
    from mpi4py import MPI

    from hydrogel_dolfinx.cli import parse_seeds

    if MPI.COMM_WORLD.size != 1:
        raise harness.HarnessError("benchmarks/fixed_range.py runs serially")
    data = harness.read_data(NAME, required=False) or {"states": {}}

    def save(states):
        harness.write_data(NAME, {**data, "states": states})

    harness.run_seeds(parse_seeds(args.seeds), data["states"], save, source_run,
                      seed_results, args.redo_failed, args.workers)


def preset_summary(states: dict) -> list[str]:
    """Per mesh: the bias of μ (mean error over the tangent states) with its 2-s.e. bound, the
    scatter of one state's error, and the cost; then the cheapest mesh whose bound is within
    2 % and 0.5 % (the targets of the default and the accurate preset)."""
    lines, rows = [], {}
    for name, h in MESHES.items():
        if name == REFERENCE:
            continue
        err, cost = [], []
        for entry in states.values():
            r, ref = entry["variants"].get(name, {}), entry["variants"].get(REFERENCE, {})
            if harness.is_tangent(r) and harness.is_tangent(ref):
                err.append(r["mu_linear"] / ref["mu_linear"] - 1)
                if "carried_from" not in r:
                    cost.append(r["relax_s"] + r["mu_linear_s"])
        if len(err) < 2:
            continue
        e = np.asarray(err)
        bound = abs(e.mean()) + 2 * e.std(ddof=1) / np.sqrt(e.size)
        rows[name] = (bound, np.mean(cost))
        base = rows.get("h0.10", (np.nan, np.nan))[1]
        lines.append([name, f"{RANGE / h:.3g}", e.size, f"{e.mean():+.2%}", f"{bound:.2%}",
                      f"{e.std(ddof=1):.2%}", f"{np.mean(cost):.1f}",
                      f"{np.mean(cost) / base:.1f}"])
    lines = harness.table(["mesh", "R/h", "tangent states", "bias: mean μ err",
                           "bound: abs. mean + 2 s.e.", "one state: s.d. of μ err",
                           "cost per state (s)", "cost / h = 0.1"], lines)
    for target in (0.02, 0.005):
        ok = [n for n, (b, _) in rows.items() if b <= target]
        best = min(ok, key=lambda n: rows[n][1]) if ok else None
        lines.append("")
        lines.append(f"Cheapest mesh with μ within {target:.1%} of {_h(REFERENCE)} (bound): "
                     f"{best or 'none of those measured'}.")
    return lines


def phi_summary(states: dict) -> list[str]:
    """φ and the skin fraction at equal Π against the reference mesh."""
    rows = []
    for name, h in MESHES.items():
        dphi, dskin = [], []
        for entry in states.values():
            r, ref = entry["variants"].get(name, {}), entry["variants"].get(REFERENCE, {})
            if "phi" in r and "phi" in ref:
                dphi.append(abs(r["phi"] / ref["phi"] - 1))
                dskin.append(abs(r["skin_fraction"] / ref["skin_fraction"] - 1))
        if dphi:
            rows.append([name, f"{RANGE / h:.3g}", len(dphi), f"{np.mean(dphi):.3%}",
                         f"{np.max(dphi):.3%}", f"{np.mean(dskin):.2%}"])
    return harness.table(["mesh", "R/h", "states", "φ err, mean abs.", "φ err, largest",
                          "skin fraction err, mean abs."], rows)


def limit_summary(states: dict) -> list[str]:
    """How far the reference itself is from the Richardson limit, and the observed order."""
    gaps, orders, failed = [], [], 0
    for entry in states.values():
        v = entry["variants"]
        limit, order = harness.richardson([harness.num(v.get(n, {}).get("mu_linear"))
                                           for n in SERIES],
                                  [MESHES[n] for n in SERIES])
        tangent = all(harness.is_tangent(v.get(n, {})) for n in SERIES)
        if np.isfinite(limit) and order > 0 and tangent:
            gaps.append(v[REFERENCE]["mu_linear"] / limit - 1)
            orders.append(order)
        else:
            failed += 1
    if not gaps:
        return ["No state has a Richardson limit."]
    g = np.abs(gaps)
    return [f"Richardson limit of {', '.join(_h(n) for n in SERIES)} found in {len(gaps)} of "
            f"{len(gaps) + failed} states (the others are not monotone, have order ≤ 0 or "
            "are not tangent): "
            f"{_h(REFERENCE)} lies within {g.mean():.3%} of it on average (largest {g.max():.3%}); "
            f"observed order: median {np.median(orders):.1f} "
            f"(range {min(orders):.1f}–{max(orders):.1f})."]


def report(args) -> list:
    data = harness.read_data(NAME)
    states = harness.by_seed(data["states"])
    lines = [f"N = 16, NΩ = 1/133, R = {RANGE} for every mesh, the coarse mesh's "
             f"equilibrium carried to each finer one; machine {data['machine']['node']}. "
             f"μ: linear response; errors against {_h(REFERENCE)}.", "",
             f"### Every state: μ against {_h(REFERENCE)}", "",
             *harness.error_summary(states, MESHES, REFERENCE), "", *limit_summary(states),
             "", "### Presets: bias, scatter and cost", "", *preset_summary(states),
             "", "### φ and skin fraction at equal Π", "", *phi_summary(states), ""]
    h = [MESHES[n] for n in SERIES]
    for key, entry in states.items():
        lines += harness.state_lines(key, entry, REFERENCE, SERIES, h)
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force), figure(states)]


def figure(states: dict):
    """Each state's μ error against h (mean ± 2 s.e. over them) and against cost."""
    fig = harness.figure(figsize=(10, 4))
    ax1, ax2 = fig.subplots(1, 2)
    names = [n for n in MESHES if n != REFERENCE]
    colors = {"low": "tab:blue", "high": "tab:red"}
    errors, costs = {n: [] for n in names}, {n: [] for n in names}
    for key, entry in states.items():
        v = entry["variants"]
        ref = v.get(REFERENCE, {})
        ok = [n for n in names if harness.is_tangent(v.get(n, {})) and harness.is_tangent(ref)]
        err = [100 * (v[n]["mu_linear"] / ref["mu_linear"] - 1) if n in ok else np.nan
               for n in names]
        ax1.plot([MESHES[n] for n in names], err, "-", color=colors[key.split("_")[1]],
                 alpha=0.3, lw=0.8)
        for n, e in zip(names, err, strict=True):
            if n in ok:
                errors[n].append(e)
                costs[n].append(v[n]["relax_s"] + v[n]["mu_linear_s"])
    shown = [n for n in names if len(errors[n]) > 1]
    mean = np.array([np.mean(errors[n]) for n in shown])
    bar = np.array([2 * np.std(errors[n], ddof=1) / np.sqrt(len(errors[n])) for n in shown])
    ax1.errorbar([MESHES[n] for n in shown], mean, bar, fmt="ko-", lw=2, capsize=3,
                 label="mean ± 2 s.e.")
    for level, color in colors.items():
        ax1.plot([], [], color=color, label=f"one state, Π ≈ {'2' if level == 'low' else '6'}")
    cost = [np.mean(costs[n]) for n in shown]
    ax2.errorbar(cost, mean, bar, fmt="ko", capsize=3)
    ref_cost = [e["variants"][REFERENCE]["relax_s"] + e["variants"][REFERENCE]["mu_linear_s"]
                for e in states.values() if harness.is_tangent(e["variants"].get(REFERENCE, {}))
                and "carried_from" not in e["variants"][REFERENCE]]
    if ref_cost:
        ax2.plot([np.mean(ref_cost)], [0.0], "ko", mfc="none")
        shown.append(REFERENCE)
        cost.append(np.mean(ref_cost))
        mean = np.append(mean, 0.0)
    for n, x, y in zip(shown, cost, mean, strict=True):
        ax2.annotate(f"h = {MESHES[n]:g}", (x, y), textcoords="offset points", xytext=(6, 4),
                     fontsize=8)
    for ax in (ax1, ax2):
        for level, style in ((2.0, "--"), (0.5, ":")):
            for sign in (1, -1):
                ax.axhline(sign * level, color="0.5", lw=0.8, ls=style)
        ax.axhline(0, color="0.8", lw=0.6)
        ax.set_ylabel(f"μ / μ({_h(REFERENCE)}) − 1  (%)")
        ax.set_xscale("log")
    ax1.set_xticks([MESHES[n] for n in MESHES], [f"{MESHES[n]:g}" for n in MESHES])
    ax1.minorticks_off()
    ax2.set_xticks([10, 20, 50, 100, 200, 500], ["10", "20", "50", "100", "200", "500"])
    ax2.minorticks_off()
    ax1.set_xlabel(f"surface spacing h (R = {RANGE} fixed)")
    ax2.set_xlabel("wall s per state: equilibria after a 0.5 % step + μ (linear response)")
    ax1.legend(fontsize=8)
    fig.tight_layout()
    return harness.save_figure(fig, OUT / f"{NAME}.png", dpi=120)


def options(p) -> None:
    p.add_argument("--seeds", default="1-12", help="range a-b or comma list")
    p.add_argument("--redo-failed", action="store_true",
                   help="rerun the meshes that did not converge in the saved results, each "
                        "carried from the next coarser mesh's equilibrium")
    p.add_argument("--workers", type=int, default=1, help="seeds at a time (processes)")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
