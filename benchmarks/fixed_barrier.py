"""The barrier's d̂ and h at fixed packings: how μ, slip and skin move with the contact width.

A compression with the barrier at one (d̂, h) changes its path with either (rearrangements
come at other states), so the compressions of ``contact_models.py`` compare ensembles. Here
the packing is held: each source state (a tangent snapshot at φ ≈ 1.9 and 2.1 of the
d̂ = 0.03, default-mesh compressions of ``contact_models.py``, N = 16, NΩ = 1/133 and 1/20)
is carried to each variant's mesh and contact width, re-equilibrated at the source's Π
(:func:`harness.measure_carried`), and measured: μ by both routes, the slip amplitude A, the
facet strain B between network vertices, the Delaunay spread, the skin fraction, and the
cost.

The variants cross d̂ = 0.03, 0.01 (and 0.07) with h = 0.07, 0.05, 0.035, so that the
effect of the contact width and of the surface spacing can be told apart. The plain pair sum
of the barrier counts a contact at a node shared by two edges twice (a ripple of the energy
along the surface, see ``contact/barrier.py``), and with d̂ ≪ h each vertex's contact force
is a point load on one edge of the other surface: both make the polygonal surfaces resist
sliding past one another on the scale of h, which would raise μ and lower the slip until
h → 0. A variant whose d̂ exceeds the source's starts from the state expanded by
``EXPAND`` in ln L (its barrier would start far inside its width); d̂ = 0.1 and 0.003 from a
d̂ = 0.03 state did not converge within 400 iterations and are not run.

The same crossing with the smooth barrier (``--contact smooth-barrier``: a partition of
unity over the edges, no double count, frictionless on flat surfaces) from the same sources
tells whether a law without the ripple converges in h.

    python benchmarks/fixed_barrier.py [--states 1.9,2.1] [--report-only]

Raw results: ``benchmarks/data/fixed_barrier.json`` (variants done are kept: the run
resumes); the report is made from it alone.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import harness
import numpy as np

NAME = "fixed_barrier"
SOURCES = harness.OUTPUT / "contact_models" / "runs"
SOURCE_DHAT = 0.03
VARIANTS = {  # name: (d̂, h, contact)
    "d0.03_h0.07": (0.03, 0.07, "barrier"),
    "d0.01_h0.07": (0.01, 0.07, "barrier"),
    "d0.03_h0.05": (0.03, 0.05, "barrier"),
    "d0.01_h0.05": (0.01, 0.05, "barrier"),
    "d0.03_h0.035": (0.03, 0.035, "barrier"),
    "d0.01_h0.035": (0.01, 0.035, "barrier"),
    "d0.07_h0.035": (0.07, 0.035, "barrier"),
}
# the smooth barrier on the same (d̂, h) crossing, without the d̂/h = 2 case
VARIANTS.update({f"smooth_{name}": (dhat, h, "smooth-barrier")
                 for name, (dhat, h, _) in list(VARIANTS.items()) if dhat != 0.07})
EXPAND = 0.01
BUDGET = 400  # Newton iterations per solve: the carry is a large perturbation at small d̂
FACETS = ("slip_A", "strain_B_vertex", "delaunay_std", "n_fit")


def _sources(phis) -> list[tuple[Path, Path]]:
    """(run, snapshot) of every tangent source state."""
    from hydrogel_dolfinx.protocols.compression import snapshot_name

    out = []
    for run in sorted(SOURCES.glob(f"barrier_{SOURCE_DHAT:g}_nomega*_seed*")):
        if not run.is_dir():
            continue
        for phi in phis:
            state = run / "snapshots" / f"{snapshot_name(phi)}.npz"
            if state.exists():
                with np.load(state) as f:
                    row = json.loads(str(f["row"]))
                if harness.is_tangent(row):
                    out.append((run, state))
    return out


def _variant(source, dhat: float, h: float, contact: str) -> dict:
    from hydrogel_dolfinx.analysis.state import analyse_state, summary

    cfg = dataclasses.replace(source.config, barrier_width=dhat, surface_spacing=h,
                              contact_range=None, resolution="default", contact=contact)
    keep: list = []
    stretch = EXPAND if dhat > source.config.barrier_width else 0.0
    out = harness.measure_carried(source, cfg, BUDGET, stretch=stretch, keep=keep)
    if out["converged"]:
        s = summary(analyse_state(keep[0], 1e-4))
        out.update({k: s[k] for k in FACETS})
        out["min_gap_over_dhat"] = keep[0].contact.min_distance() / dhat
    for m in keep:
        m.close()
    return out


def run(args) -> None:
    from mpi4py import MPI

    from hydrogel_dolfinx.model import PackingModel

    sources = _sources([float(v) for v in args.states.split(",")])
    if not sources:
        raise harness.HarnessError(f"no tangent d̂ = {SOURCE_DHAT} snapshots in "
                                   f"{harness.relative(SOURCES)}: run contact_models.py first")
    data = harness.read_data(NAME, required=False) or {"states": {}}
    for run_dir, state in sources:
        key = f"{run_dir.name}/{state.stem}"
        entry = data["states"].setdefault(key, {"variants": {}})
        todo = [v for v in VARIANTS if v not in entry["variants"]]
        if not todo:
            continue
        source = PackingModel.from_run(run_dir, state=state, comm=MPI.COMM_SELF)
        obs = source.observables()
        entry.update(n_omega=source.config.n_omega, phi=obs["phi"], pressure=obs["pressure"])
        for name in todo:
            print(f"{key}: {name} ...", flush=True)
            entry["variants"][name] = _variant(source, *VARIANTS[name])
            harness.write_data(NAME, data)  # each variant kept as it is done
        source.close()


def _tangent(result: dict | None) -> bool:
    """Converged, and μ by the two routes within 5 % (else the shear step set off a
    rearrangement, and μ, slip and strain measure that event)."""
    return bool(result and result.get("converged") and harness.is_tangent(result))


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    states = data["states"]
    lines = [f"Each source is a tangent d̂ = {SOURCE_DHAT:g} state of `contact_models.py` "
             f"(N = 16, default mesh), carried to each variant and re-equilibrated at its Π "
             f"(to {harness.PRESSURE_TOL:g}); {len(states)} states; machine "
             f"{harness.machines_line(data)}. Means ± s.e. over the tangent states "
             f"(count in brackets); the relative μ difference is against the same state's "
             f"d̂ = {SOURCE_DHAT:g}, h = 0.07 variant.", ""]
    rows = []
    for name, (dhat, h, contact) in VARIANTS.items():
        ref = ("smooth_" if contact == "smooth-barrier" else "") + f"d{SOURCE_DHAT:g}_h0.07"
        res = [s["variants"].get(name, {}) for s in states.values()]
        converged = [r for r in res if r.get("converged")]
        ok = [r for r in converged if _tangent(r)]
        pairs = [(s["variants"][name], s["variants"][ref]) for s in states.values()
                 if _tangent(s["variants"].get(name)) and _tangent(s["variants"].get(ref))]

        def rel(key, pairs=pairs):
            return harness.mean_se([100 * (harness.num(a[key]) / harness.num(b[key]) - 1)
                         for a, b in pairs])

        rows.append([contact, f"{dhat:g}", f"{h:g}", f"{dhat / h:.2f}",
                     f"{len(converged)} of {len(res)} ({len(ok)})",
                     harness.mean_se([harness.num(r["mu_linear"]) for r in ok]), rel("mu_linear"),
                     harness.mean_se([harness.num(r["slip_A"]) for r in ok]),
                     harness.mean_se([harness.num(r["strain_B_vertex"]) for r in ok]),
                     harness.mean_se([harness.num(r["delaunay_std"]) for r in ok]),
                     harness.mean_se([harness.num(r["skin_fraction"]) for r in ok]),
                     harness.mean_se([harness.num(r["relax_s"]) for r in ok])])
    lines += harness.table(["contact", "d̂", "h", "d̂/h", "converged (tangent)", "μ (linear)",
                            "μ vs the same law at d̂ = 0.03, h = 0.07 (%)",
                            "slip A", "facet strain B", "Delaunay s.d.", "skin fraction",
                            "re-equilibrium (s)"], rows) + [""]
    return [harness.write_report(harness.output_dir(NAME) / "fixed_barrier.md", lines,
                                 force=args.force)]


def options(p) -> None:
    p.add_argument("--states", default="1.9,2.1", help="φ of the source snapshots")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
