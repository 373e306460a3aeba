"""Which states need the strain step: the Hessian's inertia against the step's tangent verdict.

A state's μ enters the statistics only where the two routes agree (linear response and an
ε = 1e-4 strain step within 5 %: ``tangent_states``). The strain step is the expensive half;
a cheaper certificate would have to select the same states. The cheapest one at hand is the
inertia every accepted state already has (no negative eigenvalue beyond the rigid modes).
This report sets the two verdicts side by side on every state of the committed compression
runs that recorded both (``benchmarks/data/contact_models.json``: 16 particles, to Π = 10 NkT,
four contact laws), and puts μ's share of the run time beside it — the most any certificate
could save.

    python benchmarks/mu_certificate.py          # nothing to measure: a report of the data

Measures nothing; regenerate the source data with ``python benchmarks/contact_models.py``.
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np

NAME = "mu_certificate"
SOURCE = "contact_models"
EDGES = (0.01, 0.5, 1.0, 3.0, 10.5)  # Π ranges (NkT): μ is measured from Π = 0.01 up


def _law(variant: str) -> str:
    return {"node": "node pairs", "barrier": "barrier", "smooth": "smooth barrier"}[
        variant.split("_")[0]]


def tally(runs: dict) -> dict:
    """Per contact law: states with μ by both routes, how many have a positive-definite
    Hessian, how many are tangent by the strain step, and the time spent on μ."""
    out: dict = {}
    for r in runs.values():
        if "mu_step" not in r["columns"]:  # ended before its first state
            continue
        c = {k: np.array([harness.num(v) for v in vals]) for k, vals in r["columns"].items()}
        measured = np.isfinite(c["mu_linear"]) & np.isfinite(c["mu_step"])
        definite = measured & (c["negative_eigenvalues"] == 0)
        tangent = measured & harness.tangent(c["mu_linear"], c["mu_step"])
        t = out.setdefault(_law(r["variant"]), dict.fromkeys(
            ("runs", "measured", "definite", "tangent", "definite_not_tangent", "mu_s",
             "run_s"), 0))
        t["runs"] += 1
        t["measured"] += int(measured.sum())
        t["definite"] += int(definite.sum())
        t["tangent"] += int(tangent.sum())
        t["definite_not_tangent"] += int((definite & ~tangent).sum())
        t["mu_s"] += float(np.nansum(c["shear_wall_s"]))
        t["run_s"] += harness.num(r["wall_s"])
    return out


def by_pressure(runs: dict) -> dict:
    """Per contact law and Π range: (states with μ by both routes, of them not tangent)."""
    out: dict = {}
    for r in runs.values():
        if "mu_step" not in r["columns"]:
            continue
        c = {k: np.array([harness.num(v) for v in r["columns"][k]])
             for k in ("pressure", "mu_linear", "mu_step")}
        measured = np.isfinite(c["mu_linear"]) & np.isfinite(c["mu_step"])
        off = measured & ~harness.tangent(c["mu_linear"], c["mu_step"])
        for lo, hi in zip(EDGES[:-1], EDGES[1:], strict=True):
            inside = (c["pressure"] >= lo) & (c["pressure"] < hi)
            t = out.setdefault((_law(r["variant"]), lo), [0, 0])
            t[0] += int((measured & inside).sum())
            t[1] += int((off & inside).sum())
    return out


def run(args) -> None:
    """Nothing to measure: the report reads the compression runs' data directly."""


def report(args) -> list[Path]:
    data = harness.read_data(SOURCE)
    rows = []
    for law, t in tally(data["runs"]).items():
        share = t["definite_not_tangent"] / max(t["measured"], 1)
        rows.append([law, t["runs"], t["measured"], t["definite"], t["tangent"],
                     f"{t['definite_not_tangent']} ({100 * share:.1f} %)",
                     f"{100 * t['mu_s'] / t['run_s']:.1f} %"])
    lines = [f"From `benchmarks/data/{SOURCE}.json` (measured {data['source'].rsplit(', ', 1)[-1]}"
             f", machine {harness.machines_line(data)}): every state with μ by both "
             "routes.", "",
             *harness.table(["contact law", "runs", "states with μ", "Hessian positive "
                             "definite", "tangent by the strain step",
                             "definite but not tangent", "μ (both routes) / run wall"], rows),
             "",
             "Every accepted state is a minimum (the protocol refuses saddles), so the inertia "
             "passes every state, while the two routes disagree on the states of the sixth "
             "column: the ε = 1e-4 step crosses to another branch, or the lowest eigenvalue is "
             "so small that the linear response is its mode's. Inertia is therefore no "
             "certificate. One from the lowest eigenpair and the linear-response drive along "
             "it would need that eigenpair at every state (not measured here). The last "
             "column bounds what any certificate saves.", "",
             "Where the routes disagree, by Π (states not tangent / states with μ):", ""]
    table = by_pressure(data["runs"])
    laws = list(dict.fromkeys(law for law, _ in table))
    ranges = [f"{lo:g}–{min(hi, 10):g}" for lo, hi in zip(EDGES[:-1], EDGES[1:], strict=True)]
    rows = [[law, *(f"{table[(law, lo)][1]} / {table[(law, lo)][0]}"
                    for lo in EDGES[:-1])] for law in laws]
    lines += harness.table(["contact law", *(f"Π = {r}" for r in ranges)], rows) + [""]
    top = EDGES[-2]
    off = sum(table[(law, top)][1] for law in laws)
    if off == 0:
        lines += [f"Above Π = {top:g} NkT every state of these runs is tangent: there the "
                  "strain step only confirms the linear response; near jamming it is what "
                  "finds the states that rearrange.", ""]
    else:
        total = sum(table[(law, top)][0] for law in laws)
        lines += [f"Above Π = {top:g} NkT only {off} of {total} states are not tangent: "
                  "the strain step matters near jamming, where packings rearrange.", ""]
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force)]


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report))
