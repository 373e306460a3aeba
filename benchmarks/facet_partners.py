"""The barrier's facet partner rule: which particles share a facet, and which nodes it has.

A node's contact partner decides the facets. The barrier contacts reuse the node-pair rule
(nearest node of another particle) with the cut-off d̂ + the longest surface edge: a node
facing a surface within d̂ has a node of it that close. That reach also takes in particles up
to one edge beyond d̂ apart, which do not touch. Three rules, on the same states:

* ``reach``: that rule alone (the barrier's rule before the contact filter);
* ``touching``: the same, kept only for particles that touch (a vertex–edge gap below d̂
  somewhere): the rule in use, so a facet joins particles in contact;
* ``edge``: the particle of the nearest edge of another particle within d̂ — each facet ends
  where the gap passes d̂, farther from its junction than the reach rule's ends.

Paired differences of slip A, facet strain B between network vertices and (a control the
rule cannot touch) the Delaunay spread tell what each rule does to the reported numbers.

Runs: 16 particles, NΩ = 1/133 and 1/20, seeds 1–2, the plain and the smooth barrier at
d̂ = 0.03 on the default mesh, compressed to Π = 4 NkT without μ along the way, with the
snapshots of ``contact_models.py`` (φ ≈ 1.5, 1.9, 2.1). At each snapshot μ by both routes
(the tangent verdict), then the state analysis with each rule.

    python benchmarks/facet_partners.py [--seeds 1-2] [--workers 2]
    python benchmarks/facet_partners.py --report-only

Runs are resumable (``output/facet_partners/runs``); the per-state numbers are kept in
``benchmarks/data/facet_partners.json`` and the report is made from it alone.
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np

NAME = "facet_partners"
OUT = harness.OUTPUT / NAME
N_SIDE = 4
TARGET = 4.0
N_OMEGAS = ("1/133", "1/20")
LAWS = {"barrier": "barrier, d̂ = 0.03", "smooth-barrier": "smooth barrier, d̂ = 0.03"}
SNAPSHOTS = "1.5,1.9,2.1"
EPS = 1e-4
KEYS = ("n_facets", "n_fit", "slip_A", "strain_B_vertex", "delaunay_std")


def _run_name(law: str, n_omega: str, seed: int) -> str:
    return f"{law}_nomega{n_omega.replace('/', '_')}_seed{seed}"


def rules(item) -> dict:
    """The three partner rules of a barrier item, each as a function giving (partner, reach)."""
    return {"reach": item.reach_partners, "touching": item.facet_partners,
            "edge": lambda: (item.kernel.nearest_partner(), item.reach_partners()[1])}


def measure(path: Path, state: Path) -> dict:
    """μ by both routes, then the facet numbers with each rule, at one snapshot."""
    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.shear import shear_columns
    from hydrogel_dolfinx.analysis.state import analyse_state, summary
    from hydrogel_dolfinx.model import PackingModel

    model = PackingModel.from_run(path, state=state, comm=MPI.COMM_SELF)
    try:
        mu = shear_columns(model, EPS, float("nan"))
        out = {"phi": model.observables()["phi"], "pressure": model.observables()["pressure"],
               "mu_linear": mu["mu_linear"], "mu_step": mu["mu_step"],
               "contacts": len(model.contact.contacts())}
        for rule, partners in rules(model.contact).items():
            model.contact.facet_partners = partners  # what analyse_state asks the item for
            try:
                a = analyse_state(model, EPS)
            except RuntimeError as err:  # never a number from an unconverged shear step
                out[rule] = {"failed": str(err)}
                continue
            s = summary(a)
            contacts = model.contact.contacts()
            pairs = {f.particles for f in a.facets}
            out[rule] = {**{k: s[k] for k in KEYS},
                         "facet_pairs": len(pairs),
                         "not_touching": len(pairs - contacts),
                         "contacts_without_facet": len(contacts - pairs)}
        return out
    finally:
        model.close()


def run(args) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from hydrogel_dolfinx.cli import parse_seeds
    from hydrogel_dolfinx.protocols.ensemble import launch

    jobs = [(law, w, s) for s in parse_seeds(args.seeds) for w in N_OMEGAS for law in LAWS]

    def one(job):
        law, n_omega, seed = job
        return launch(OUT / "runs", N_SIDE, n_omega, seed, TARGET,
                      name=_run_name(law, n_omega, seed),
                      extra=["--contact", law, "--barrier-width", "0.03", "--polish", "plain",
                             "--no-shear", "--snapshots", SNAPSHOTS])

    with ThreadPoolExecutor(args.workers) as pool:
        paths = list(pool.map(one, jobs))
    harness.check_runs(paths)
    data = harness.read_data(NAME, required=False) or {"states": {}}
    for (law, n_omega, seed), path in zip(jobs, paths, strict=True):
        for state in sorted((path / "snapshots").glob("*.npz")):
            key = f"{path.name}/{state.stem}"
            if key in data["states"]:
                continue
            print(f"{key} ...", flush=True)
            data["states"][key] = {"law": law, "n_omega": n_omega, "seed": seed,
                                   **measure(path, state)}
            harness.write_data(NAME, data)  # after each state: a long stage


def _paired(states: list[dict], rule: str, key: str) -> str:
    """mean ± s.e. of ``rule`` − reach over the states, and the largest |difference|."""
    d = np.array([harness.num(s[rule][key]) - harness.num(s["reach"][key]) for s in states])
    d = d[np.isfinite(d)]
    if d.size == 0:
        return "—"
    se = np.std(d, ddof=1) / np.sqrt(d.size) if d.size > 1 else float("nan")
    return f"{np.mean(d):+.4f} ± {se:.4f} (max {np.max(np.abs(d)):.4f})"


def _complete(s: dict) -> bool:
    return all(rule in s and "failed" not in s[rule] for rule in ("reach", "touching", "edge"))


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    ok = [s for s in data["states"].values() if _complete(s)]
    rows = []
    for law, label in LAWS.items():
        for tangent_only in (False, True):
            sel = [s for s in ok if s["law"] == law
                   and (not tangent_only or harness.is_tangent(s))]
            if not sel:
                continue
            for rule in ("touching", "edge"):
                changed = sum(s[rule]["facet_pairs"] != s["reach"]["facet_pairs"] for s in sel)
                rows.append([label, "tangent" if tangent_only else "all", len(sel), rule,
                             sum(s["reach"]["not_touching"] for s in sel),
                             sum(s[rule]["not_touching"] for s in sel),
                             sum(s[rule]["contacts_without_facet"] for s in sel), changed,
                             *(_paired(sel, rule, k) for k in ("slip_A", "strain_B_vertex",
                                                               "delaunay_std"))])
    failed = sorted(k for k, s in data["states"].items() if not _complete(s))
    lines = [f"{data['source']}; machine {harness.machines_line(data)}. 16 "
             "particles, NΩ = 1/133 and 1/20, seeds 1–2, d̂ = 0.03, default mesh; snapshots "
             "at φ ≈ 1.5, 1.9, 2.1; one shear step ε = 1e-4 per state. Each rule against the "
             "reach rule on the same states (mean ± s.e. of the difference, and its largest "
             "size). Facets between particles that do not touch are summed over the states.",
             "",
             *harness.table(["contact", "which states", "n", "rule", "facets not touching, reach",
                             "facets not touching, rule", "contacts without a facet, rule",
                             "states with other facet pairs", "slip A: rule − reach",
                             "facet strain B: rule − reach", "Delaunay s.d.: rule − reach"],
                            rows), ""]
    if failed:
        lines += [f"Shear step not converged (no numbers): {', '.join(failed)}.", ""]
    per_state = [[k, s["law"], f"{s['pressure']:.3f}", "yes" if harness.is_tangent(s) else "no",
                  s["contacts"], *(f"{s[r]['facet_pairs']} / {s[r]['n_fit']} / "
                                   f"{s[r]['slip_A']:.4f} / {s[r]['strain_B_vertex']:.4f}"
                                   for r in ("reach", "touching", "edge"))]
                 for k, s in sorted(data["states"].items()) if _complete(s)]
    lines += ["Per state (facet pairs / facets fitted / A / B):", "",
              *harness.table(["state", "contact", "Π", "tangent", "touching pairs", "reach",
                              "touching", "edge"], per_state), ""]
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force)]


def options(p) -> None:
    p.add_argument("--seeds", default="1-2", help="seeds of every run (default 1-2)")
    p.add_argument("--workers", type=int, default=2, help="runs at a time (default 2)")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
