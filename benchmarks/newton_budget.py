"""The Newton budget on a whole ensemble: node pairs with 100 iterations per solve phase.

The node-pair runs of the contact-model campaign (16 particles, NΩ = 1/133 and 1/20, seeds
1–6, default mesh, to Π = 10 NkT with μ at every state; ``contact_models.json``) used the
default budget of 40 Newton iterations per solve phase. The same runs again with
``--newton-iterations 100``: a solve that would have run out of iterations and rejected its
step (the step then halved) may finish instead, so the path changes. Reported per NΩ: how
far the runs get, Π against the monolith, μ(Π) in 1-NkT bins over the tangent states
(mean ± s.e.; the difference against its combined standard error), Newton iterations per
accepted step, the rejected steps and the iterations they spent (``run.json``), and wall time
per run. The budget-40 runs were made on an earlier day and engine; their wall times carry
that difference.

    python benchmarks/newton_budget.py [--seeds 1-6] [--workers 2] [--collect-only]
    python benchmarks/newton_budget.py --report-only
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import contact_models
import harness
import numpy as np
import runsets

NAME = "newton_budget"
OUT = harness.OUTPUT / NAME
BUDGET = 100
OPTIONS = ["--newton-iterations", str(BUDGET)]
COLUMNS = ("phi", "pressure", "pressure_monolith", "mu_linear", "mu_step", "snes_iterations")


def run(args) -> None:
    from hydrogel_dolfinx.cli import parse_seeds
    from hydrogel_dolfinx.protocols.ensemble import _finished, _status, launch

    jobs = [(w, s) for s in parse_seeds(args.seeds) for w in contact_models.N_OMEGAS]

    def one(job):
        n_omega, seed = job
        name = f"node_pair_it{BUDGET}_nomega{n_omega.replace('/', '_')}_seed{seed}"
        if args.collect_only:
            return OUT / "runs" / name
        return launch(OUT / "runs", contact_models.N_SIDE, n_omega, seed, contact_models.TARGET,
                      name=name, extra=OPTIONS)

    with ThreadPoolExecutor(args.workers) as pool:
        paths = list(pool.map(one, jobs))
    if not args.collect_only:
        harness.check_runs(paths)
    # the runs that ended by themselves (unfinished ones resume later)
    done = [(j, p) for j, p in zip(jobs, paths, strict=True) if _finished(_status(p))]
    data = harness.read_data(NAME, required=False) or {"runs": {}}
    for (n_omega, seed), path in done:
        info = json.loads((path / "run.json").read_text())
        data["runs"][path.name] = {
            **runsets.collect(path, COLUMNS, n_omega=n_omega, seed=seed),
            "rejected_steps": info.get("rejected_steps", 0),
            "rejected_iterations": info.get("rejected_iterations", 0)}
    harness.write_data(NAME, data)


def _reference() -> dict:
    """The campaign's node-pair runs (budget 40), by (NΩ, seed)."""
    data = harness.read_data(contact_models.NAME)
    return {(r["n_omega"], r["seed"]): r for r in data["runs"].values()
            if r.get("variant") == "node_pair"}


def _mean_pressure(runs: list[dict], edges: np.ndarray) -> list[float]:
    """Per Π bin, the mean Π of the tangent states (those μ's bins average over)."""
    P, _ = runsets.states(runs, "mu_linear")
    return [float(P[(P >= lo) & (P < hi)].mean()) if ((P >= lo) & (P < hi)).any()
            else float("nan") for lo, hi in zip(edges[:-1], edges[1:], strict=True)]


def _summary(runs: list[dict], rejected: bool) -> list:
    its = runsets.cost(runs)[0]
    dev = []
    for r in runsets.with_rows(runs):
        c = runsets.arrays(r)
        loaded = c["pressure"] >= 0.5
        dev += list(c["pressure"][loaded] / c["pressure_monolith"][loaded] - 1.0)
    top = [float(np.nanmax(runsets.arrays(r)["pressure"])) for r in runsets.with_rows(runs)]
    walls = [harness.num(r["wall_s"]) for r in runs]
    spent = (f"{sum(r['rejected_steps'] for r in runs)} "
             f"({sum(r['rejected_iterations'] for r in runs)})" if rejected else "—")
    return [f"{sum(r['status'] == 'completed' for r in runs)} of {len(runs)}",
            harness.mean_se(top), f"{100 * np.mean(dev):+.2f} %" if dev else "—",
            f"{its:.1f}", spent, f"{np.mean(walls):.0f}", f"{np.sum(walls):.0f}"]


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    reference = _reference()
    edges = np.arange(0.0, contact_models.TARGET + 1.0, 1.0)
    lines = [f"Node pairs (R = 0.6), 16 particles, default mesh, to Π = 10 NkT with μ at every "
             f"state; budget {BUDGET} measured on {harness.machines_line(data)}; budget 40: "
             "the node-pair runs of `contact_models.json` (same seeds and options).", ""]
    summary, mu_lines = [], []
    for n_omega in contact_models.N_OMEGAS:
        new = [r for r in data["runs"].values() if r["n_omega"] == n_omega]
        if not new:
            continue
        seeds = sorted(r["seed"] for r in new)
        old = [reference[(n_omega, s)] for s in seeds if (n_omega, s) in reference]
        summary += [[n_omega, "40", *_summary(old, rejected=False)],
                    [n_omega, str(BUDGET), *_summary(new, rejected=True)]]
        rows = []
        # where μ rises steeply within a bin (near jamming) its mean follows where the states
        # lie in the bin: their mean Π, beside
        where = [_mean_pressure(r, edges) for r in (old, new)]
        for lo, hi, a, b, pa, pb in zip(edges[:-1], edges[1:],
                                        runsets.binned(old, "mu_linear", edges),
                                        runsets.binned(new, "mu_linear", edges), *where,
                                        strict=True):
            diff = "—"
            if a[2] > 1 and b[2] > 1:
                se = np.hypot(a[1], b[1])
                diff = f"{b[0] - a[0]:+.4f} ± {se:.4f} ({(b[0] - a[0]) / se:+.1f} s.e.)"
            rows.append([f"{lo:g}–{hi:g}", *(f"{m:.4f} ± {s:.4f} ({n})" if n > 1 else "—"
                                             for m, s, n in (a, b)), diff,
                         f"{pa:.2f} / {pb:.2f}" if np.isfinite(pa + pb) else "—"])
        mu_lines += [f"### μ(Π), NΩ = {n_omega}", "",
                     f"Seeds {', '.join(map(str, seeds))}; tangent states. Near jamming μ "
                     "rises steeply within a bin, so a bin's mean follows where its states lie "
                     "(last column).", ""]
        mu_lines += harness.table(["Π bin", "budget 40", f"budget {BUDGET}",
                                   f"{BUDGET} − 40", "mean Π of the states, 40 / "
                                   f"{BUDGET}"], rows) + [""]
        per_seed = []
        for s in seeds:
            a = reference.get((n_omega, s))
            b = next(r for r in new if r["seed"] == s)
            per_seed.append([s, *(f"{r['status']} at Π = "
                                  f"{np.nanmax(runsets.arrays(r)['pressure']):.2f}"
                                  if r and runsets.with_rows([r]) else "—" for r in (a, b))])
        mu_lines += harness.table(["seed", "budget 40", f"budget {BUDGET}"], per_seed) + [""]
    lines += ["### Per NΩ and budget", ""]
    lines += harness.table(["NΩ", "budget", "reached Π = 10", "highest Π", "Π/Π_mono − 1 "
                            "(Π ≥ 0.5)", "Newton its / accepted step",
                            "rejected steps (their its)", "wall per run (s)",
                            "wall, all runs (s)"], summary) + [""]
    lines += mu_lines
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force)]


def options(p) -> None:
    p.add_argument("--seeds", default="1-6")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--collect-only", action="store_true",
                   help="launch nothing: collect the runs that have ended")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
