"""The paper's μ(Π) ensemble (N = 36, NΩ = 1/20, 1/133, 1/754, to Π = 10 NkT, μ at every
state) with the skin-free contact: the smooth barrier at d̂ = 0.03 on the default mesh, beside
the node-pair ensemble of ``ensemble_statistics.py`` and the 16-particle smooth-barrier runs
of ``contact_models.py``.

d̂ = 0.03 is the smallest width whose runs all reach Π = 10 with the plain polish at
N = 16 (its skin at Π = 10 is 0.9–1.25 % of the cell; d̂ = 0.01 moves μ by about 2 %); the
default mesh is 2.3–2.9 % stiffer than h = 0.05 (``contact_models.md``). The runs are the
ensemble command's, with the contact options added::

    hydrogel-dolfinx ensemble --ranks-per-run 1 --n 6 --seeds S --n-omega 1/20,1/133,1/754 \\
        --target-pressure 10 --contact smooth-barrier --barrier-width 0.03 \\
        --polish plain --out benchmarks/output/ensemble_barrier/runs

timed and collected as ``ensemble_statistics.py`` does (the data file accumulates over
invocations, so seeds can be added one at a time). The report
``benchmarks/output/ensemble_barrier/ensemble_barrier_N36.md`` has the same tables as the
node-pair ensemble's, the skin fraction and Π against the monolith per run, and μ per Π bin
of the three ensembles side by side; the figure ``mu_contact_N36.png`` draws them.

    python benchmarks/ensemble_barrier.py --seeds 1 [--n-omega 1/133 --ranks 1]
    python benchmarks/ensemble_barrier.py --report-only
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import contact_models
import ensemble_statistics as es
import harness
import numpy as np

NAME = "ensemble_barrier"
OUT = harness.OUTPUT / NAME
VARIANT = "smooth_0.03"
OPTIONS = tuple(contact_models.VARIANTS[VARIANT][0])
COLUMNS = (*es.COLUMNS, "pressure_monolith", "skin_fraction", "pressure_contact")
WIDTH = 1.0  # Π bins (NkT)


def run(args) -> None:
    es.measure(args, NAME, OUT / "runs", OPTIONS, COLUMNS)


def _node_pairs() -> dict:
    """The node-pair ensemble (N = 36), by NΩ text, as :func:`es._as_runs` gives it."""
    return es._as_runs(harness.read_data(es.NAME))


def _small(n_omegas) -> dict:
    """The 16-particle runs of the same law and width (contact_models), by NΩ text."""
    data = harness.read_data(contact_models.NAME)
    out = {t: [] for t in n_omegas}
    for r in data["runs"].values():
        if r["variant"] == VARIANT and r["n_omega"] in out and r["columns"].get("pressure"):
            n_omega = float(Fraction(r["n_omega"]))
            cols = {k: np.array([harness.num(v) for v in r["columns"][k]])
                    for k in ("pressure", "mu_step", "mu_linear")}
            out[r["n_omega"]].append((int(r["seed"]), {"config": {"n_omega": n_omega},
                                                       "columns": cols}))
    return out


def _bins(group: list, edges) -> list[dict]:
    from hydrogel_dolfinx.analysis.statistics import bin_by_pressure

    return bin_by_pressure([r for _, r in group], edges) if group else []


def _per_run_lines(data: dict) -> list[str]:
    """Skin fraction at the last state and Π against the monolith, per run."""
    rows = []
    for name, r in data["runs"].items():
        c = {k: np.array([harness.num(v) for v in r["columns"][k]])
             for k in ("pressure", "pressure_monolith", "skin_fraction", "pressure_contact")}
        sel = c["pressure"] >= 0.5
        dev = c["pressure"][sel] / c["pressure_monolith"][sel] - 1.0
        share = np.abs(c["pressure_contact"][sel] / c["pressure"][sel])
        rows.append([name, r["status"], f"{c['pressure'][-1]:.2f}",
                     f"{c['skin_fraction'][-1]:.4f}",
                     f"{100 * dev.mean():+.2f} %" if dev.size else "–",
                     f"{share.max():.4f}" if share.size else "–",
                     r.get("roundoff", "plain"), f"{harness.num(r['run_wall_s']):.0f}"])
    return ["", "Per run: the last state's Π and skin fraction (cell area outside the gel), "
                "Π/Π_monolith − 1 averaged over the states with Π ≥ 0.5 NkT, the contact "
                "layer's own pressure over the network's (largest), the solver's `--roundoff` "
                "(runs before the option: plain) and the run's wall time:",
            "", *harness.table(["run", "status", "Π at the end", "skin fraction",
                                "Π/Π_mono − 1", "contact Π / Π, largest", "round-off",
                                "wall (s)"], rows)]


def _side_by_side(data: dict, runs: dict, pairs: dict, small: dict, edges) -> list[str]:
    lines = ["", "μ (strain step, tangent states) per Π bin: node pairs at N = 36 "
                 f"(`{harness.relative(harness.data_path(es.NAME))}`), the smooth barrier at "
                 "N = 36 (this ensemble) and at N = 16 (`contact_models`, d̂ = 0.03, default "
                 "mesh; runs there used 40 Newton iterations per phase); mean ± s.e. (states):"]
    for text in data["n_omegas"]:
        cols = [_bins(pairs.get(text, []), edges), _bins(runs.get(text, []), edges),
                _bins(small.get(text, []), edges)]
        rows = []
        for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
            cells = []
            for bins in cols:
                b = bins[i] if bins else None
                cells.append(f"{b['mean']:.3f} ± {b['stderr']:.3f} ({b['count']})"
                             if b is not None and b["count"] > 1 else "–")
            b36, b16 = cols[1][i] if cols[1] else None, cols[2][i] if cols[2] else None
            ratio = "–"
            if b36 and b16 and b36["count"] > 1 and b16["count"] > 1:
                ratio = (f"{100 * (b36['mean'] / b16['mean'] - 1):+.1f} ± "
                         f"{100 * np.hypot(b36['stderr'], b16['stderr']) / b16['mean']:.1f} %")
            rows.append([f"{lo:g}–{hi:g}", *cells, ratio])
        seeds = [sorted(s for s, _ in group.get(text, [])) for group in (pairs, runs, small)]
        lines += ["", f"NΩ = {text} (seeds: node pairs {seeds[0] or '–'}, barrier N = 36 "
                      f"{seeds[1] or '–'}, barrier N = 16 {seeds[2] or '–'}):", "",
                  *harness.table(["Π bin", "node pairs, N = 36", "barrier, N = 36",
                                  "barrier, N = 16", "N = 36 / N = 16 − 1"], rows)]
    return lines


def _figure(data: dict, runs: dict, pairs: dict, small: dict, edges, path: Path) -> Path:
    from matplotlib.figure import Figure

    texts = data["n_omegas"]
    fig = Figure(figsize=(4.0 * len(texts), 3.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(texts), sharey=True))
    sets = ((pairs, "node pairs, N = 36", "C0", "o-"),
            (runs, r"smooth barrier $\hat d$ = 0.03, N = 36", "C3", "s-"),
            (small, r"smooth barrier $\hat d$ = 0.03, N = 16", "C2", "^--"))
    for ax, text in zip(axes, texts, strict=True):
        for group, label, color, fmt in sets:
            bins = [b for b in _bins(group.get(text, []), edges) if b["count"] > 1]
            if bins:
                n = len({s for s, _ in group[text]})
                ax.errorbar([b["pressure_mean"] for b in bins], [b["mean"] for b in bins],
                            yerr=[b["stderr"] for b in bins], fmt=fmt, ms=4, capsize=2,
                            color=color, label=f"{label} ({n} seed{'s' * (n > 1)})")
        ax.axhline(1.0, color="k", linewidth=0.8, linestyle=":", label="monolith: μ = NkT")
        ax.set_title(f"NΩ = {text}")
        ax.set_xlabel("Π / NkT")
        ax.set_xlim(0.0, data["target"])
        ax.grid(alpha=0.3)
        ax.legend(frameon=False, fontsize="x-small", loc="lower right")
    axes[0].set_ylabel("μ / NkT")
    axes[0].set_ylim(0.0, 1.2)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    return path


def report(args) -> list:
    data = harness.read_data(NAME)
    runs = es._as_runs(data)
    pairs, small = _node_pairs(), _small(data["n_omegas"])
    edges = np.arange(0.0, data["target"] + WIDTH, WIDTH)
    lines = [f"Contact: `{' '.join(OPTIONS)}` (the ensemble command's defaults otherwise).",
             "", *es.statistics(data, runs, WIDTH), *_per_run_lines(data),
             *_side_by_side(data, runs, pairs, small, edges)]
    n = data["n"] ** 2
    return [harness.write_report(OUT / f"ensemble_barrier_N{n}.md", lines, args.force),
            _figure(data, runs, pairs, small, edges, OUT / f"mu_contact_N{n}.png")]


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, es.options))
