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

``--study small-dhat`` holds the smooth barrier's own packings instead: the tangent
snapshots of its d̂ = 0.003 and 0.01 compressions (any mesh) and of its d̂ = 0.03, h = 0.035
ones, and with ``--states final`` the last state (Π = 10) of each, are carried to d̂ = 0.03,
0.01 and 0.003 on h = 0.07, 0.05 and 0.035. It asks, packing by packing, whether a d̂ step
shrinks as h falls (the d̂ and h effects then do not separate: part of the step would be the
polygon's corrugation, ``contact_friction.py``) and how μ moves with h at the smallest
width. Processes given different ``--sources`` can share the work.

    python benchmarks/fixed_barrier.py [--study width|small-dhat] [--states 1.9,2.1,final]
                                       [--sources PATTERNS] [--report-only]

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
# the small-width study: its sources (run-name patterns) and its (d̂, h) crossing
SMALL_SOURCES = ("smooth_0.003_definite_nomega*_seed*", "smooth_0.01_definite_nomega*_seed*",
                 "smooth_0.01_h0.05_nomega*_seed*", "smooth_0.03_h0.035_definite_nomega*_seed*")
SMALL_DHATS = (0.03, 0.01, 0.003)
SMALL_HS = (0.07, 0.05, 0.035)
SMALL_VARIANTS = {f"smooth_d{dhat:g}_h{h:g}": (dhat, h, "smooth-barrier")
                  for h in SMALL_HS for dhat in SMALL_DHATS}
STUDIES = {  # --study: (data key, source patterns, variants)
    "width": ("states", (f"barrier_{SOURCE_DHAT:g}_nomega*_seed*",), VARIANTS),
    "small-dhat": ("small_dhat_states", SMALL_SOURCES, SMALL_VARIANTS),
}
EXPAND = 0.01
FINAL = "final"  # --states: the last state of a completed compression (its checkpoint)
BUDGET = 400  # Newton iterations per solve: the carry is a large perturbation at small d̂
FACETS = ("slip_A", "strain_B_vertex", "delaunay_std", "n_fit")


def _sources(states, patterns) -> list[tuple[Path, Path]]:
    """(run, state file) of every tangent source state of the runs matching ``patterns``:
    ``states`` lists snapshot φ values, and ``final`` for the checkpoint of a completed run
    (its last state, at the target Π)."""
    from hydrogel_dolfinx.protocols.compression import snapshot_name

    out = []
    for run in sorted(r for pattern in patterns for r in SOURCES.glob(pattern)):
        if not run.is_dir():
            continue
        for name in states:
            if name == FINAL:
                state = run / "checkpoint.npz"
                done = json.loads((run / "run.json").read_text()).get("status") == "completed"
                if not (done and state.exists()):
                    continue
                with np.load(state) as f:
                    row = json.loads(str(f["rows"]))[-1]
            else:
                state = run / "snapshots" / f"{snapshot_name(float(name))}.npz"
                if not state.exists():
                    continue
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

    key_name, patterns, variants = STUDIES[args.study]
    if args.sources:
        patterns = tuple(args.sources.split(","))
    sources = _sources(args.states.split(","), patterns)
    if not sources:
        raise harness.HarnessError(f"no tangent snapshots of {', '.join(patterns)} in "
                                   f"{harness.relative(SOURCES)}: run contact_models.py first")
    for i, (run_dir, state) in enumerate(sources, 1):
        key = f"{run_dir.name}/{state.stem}"
        # read afresh: another process may have measured this state meanwhile
        stored = (harness.read_data(NAME, required=False) or {}).get(key_name, {})
        entry = stored.get(key, {"variants": {}})
        todo = [v for v in variants if v not in entry["variants"]]
        if not todo:
            continue
        source = PackingModel.from_run(run_dir, state=state, comm=MPI.COMM_SELF)
        obs = source.observables()
        entry.update(n_omega=source.config.n_omega, phi=obs["phi"], pressure=obs["pressure"],
                     source_dhat=source.config.barrier_width,
                     source_h=source.config.surface_spacing)
        for name in todo:
            print(f"[{i}/{len(sources)}] {key}: {name} ...", flush=True)
            entry["variants"][name] = _variant(source, *variants[name])
            # each variant kept as it is done; merged under a lock, so that processes given
            # other sources (--sources) keep theirs
            harness.update_data(NAME, lambda data, key=key, entry=entry:
                                data.setdefault(key_name, {}).__setitem__(key, entry))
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
    lines += _small_dhat_lines(data.get("small_dhat_states", {}))
    return [harness.write_report(harness.output_dir(NAME) / "fixed_barrier.md", lines,
                                 force=args.force)]


def _ratios(states: dict, name: str, ref: str) -> np.ndarray:
    """μ_name/μ_ref − 1 of each state tangent in both variants."""
    return np.array([harness.num(s["variants"][name]["mu_linear"])
                     / harness.num(s["variants"][ref]["mu_linear"]) - 1
                     for s in states.values()
                     if _tangent(s["variants"].get(name)) and _tangent(s["variants"].get(ref))])


def _paired(states: dict, name: str, ref: str) -> str:
    """100 (μ_name/μ_ref − 1) over the states tangent in both, as mean ± s.e. (count)."""
    return harness.mean_se(100 * _ratios(states, name, ref))


def _made_on(states: dict, h: float) -> dict:
    """The states whose source compression ran on mesh ``h``."""
    return {k: st for k, st in states.items() if np.isclose(st.get("source_h", np.nan), h)}


def dhat_factor(states: dict, h: float) -> tuple[float, float, int]:
    """(factor, standard error, fewest states of a step): μ(d̂ = 0.003)/μ(d̂ = 0.03) of the
    small-width states made on mesh ``h`` (only d̂ changes), the product of the mean paired
    steps 0.03 → 0.01 → 0.003 (each over the states tangent in both; the errors added in
    quadrature); nan where a step has fewer than two states."""
    home = _made_on(states, h)
    factor, var, fewest = 1.0, 0.0, np.inf
    for a, b in zip(SMALL_DHATS[:-1], SMALL_DHATS[1:], strict=True):
        r = _ratios(home, f"smooth_d{b:g}_h{h:g}", f"smooth_d{a:g}_h{h:g}")
        if r.size < 2:
            return np.nan, np.nan, r.size
        factor *= 1 + r.mean()
        var += (r.std(ddof=1) / np.sqrt(r.size) / (1 + r.mean())) ** 2
        fewest = min(fewest, r.size)
    return factor, factor * np.sqrt(var), int(fewest)


def _small_dhat_rows(states: dict) -> list[list]:
    rows = []
    for name, (dhat, h, _) in SMALL_VARIANTS.items():
        res = [s["variants"][name] for s in states.values() if name in s["variants"]]
        if not res:
            continue
        ok = [r for r in res if _tangent(r)]
        k = SMALL_DHATS.index(dhat)
        wider = f"smooth_d{SMALL_DHATS[k - 1]:g}_h{h:g}" if k else None
        rows.append([f"{dhat:g}", f"{h:g}",
                     f"{sum(bool(r.get('converged')) for r in res)} of {len(res)} ({len(ok)})",
                     harness.mean_se([harness.num(r["mu_linear"]) for r in ok]),
                     _paired(states, name, wider) if wider else "",
                     _paired(states, name, f"smooth_d{dhat:g}_h{SMALL_HS[0]:g}")
                     if h != SMALL_HS[0] else "",
                     harness.mean_se([harness.num(r["slip_A"]) for r in ok]),
                     harness.mean_se([harness.num(r["skin_fraction"]) for r in ok]),
                     harness.mean_se([harness.num(r["min_gap_over_dhat"]) for r in ok]),
                     harness.mean_se([harness.num(r["relax_s"]) for r in ok])])
    return rows


def _home_rows(states: dict) -> list[list]:
    """Per source mesh: the paired d̂ steps of its states on that mesh (all Π together)."""
    rows = []
    for h in SMALL_HS:
        home = _made_on(states, h)
        if home:
            rows.append([f"{h:g}", str(len(home)), *(
                _paired(home, f"smooth_d{b:g}_h{h:g}", f"smooth_d{a:g}_h{h:g}")
                for a, b in zip(SMALL_DHATS[:-1], SMALL_DHATS[1:], strict=True))])
    return rows


def _small_dhat_lines(states: dict) -> list[str]:
    """The small-width study: per (d̂, h) the paired d̂ step and h trend, then μ state by
    state (a state's μ moves with its packing far more than with d̂ or h)."""
    if not states:
        return []
    widths = ", ".join(f"{d:g}" for d in SMALL_DHATS)
    meshes = ", ".join(f"{h:g}" for h in SMALL_HS)
    lines = ["### At the smallest widths: the smooth barrier's own packings on three meshes", "",
             f"`--study small-dhat`: {len(states)} tangent states (the snapshots at φ ≈ 1.9 "
             f"and 2.1 and, with `--states final`, the last state) of the smooth barrier's "
             f"d̂ ≤ 0.01 compressions and of its d̂ = 0.03, h = 0.035 ones "
             f"(N = 16), each carried to d̂ = {widths} on h = {meshes} and re-equilibrated at "
             f"its Π. A step in d̂ is the same state's μ against the next wider d̂ on the same "
             f"mesh, an h trend against h = {SMALL_HS[0]:g} at the same d̂ (mean ± s.e. "
             f"(count) over the states tangent in both). If the d̂ and h effects separate, "
             f"a d̂ step is the same on every mesh. A state cannot be carried to a wider "
             f"d̂ where a facet ends in a corner sharper than the wider ramp allows: a vertex "
             f"of the other particle then lies in that ramp's wedge, an inadmissible start "
             f"(listed below the table).", ""]
    groups: dict[str, dict] = {}
    for key, st in states.items():  # by snapshot: the two φ lie at different distances
        groups.setdefault(key.split("/")[-1], {})[key] = st  # from a rearrangement
    for stem, group in sorted(groups.items()):
        pressures = [st["pressure"] for st in group.values()]
        label = ("the last state of each run" if stem == "checkpoint"
                 else stem.replace("phi_", "φ ≈ "))
        lines += [f"{label} (Π = {min(pressures):.2f}–"
                  f"{max(pressures):.2f}, {len(group)} states):", "",
                  *harness.table(["d̂", "h", "converged of tried (tangent)", "μ (linear)",
                                  "μ vs the next wider d̂, same h (%)",
                                  f"μ vs h = {SMALL_HS[0]:g}, same d̂ (%)", "slip A",
                                  "skin fraction", "closest gap / d̂", "re-equilibrium (s)"],
                                 _small_dhat_rows(group)), ""]
    lines += ["The d̂ steps on each source's own mesh (only d̂ changes; a state carried to "
              "another mesh is a packing that mesh did not make, nearer to or further from a "
              "rearrangement, so the h trends above mix the mesh with the carry):", "",
              *harness.table(["source mesh h", "states", *(
                  f"μ(d̂ = {b:g}) / μ(d̂ = {a:g}) − 1 (%)"
                  for a, b in zip(SMALL_DHATS[:-1], SMALL_DHATS[1:], strict=True))],
                  _home_rows(states)), ""]
    failed = {}
    for s in states.values():
        for name, r in s["variants"].items():
            if not r.get("converged"):
                failed.setdefault(r.get("reason", "?"), []).append(name)
    for reason, names in failed.items():
        lines.append(f"- not converged, {reason}: " + ", ".join(
            f"{names.count(n)} × {n}" for n in SMALL_VARIANTS if n in names))
    if failed:
        lines.append("")
    per_state = []
    for key, s in states.items():
        cells = []
        for name in SMALL_VARIANTS:
            r = s["variants"].get(name)
            cells.append("" if r is None else "—" if not r.get("converged")
                         else f"{harness.num(r['mu_linear']):.4f}"
                         + ("" if _tangent(r) else " (not tangent)"))
        per_state.append([key, f"{s['pressure']:.2f}", *cells])
    header = ["source state", "Π", *(f"d̂ = {d:g}, h = {h:g}"
                                      for d, h, _ in SMALL_VARIANTS.values())]
    return lines + ["μ (linear) state by state (— not converged, blank not tried):", "",
                    *harness.table(header, per_state), ""]


def options(p) -> None:
    p.add_argument("--states", default="1.9,2.1",
                   help=f"φ of the source snapshots, and {FINAL!r} for the last state of each "
                        "completed run")
    p.add_argument("--sources", default="",
                   help="comma list of run-name patterns to take the sources from (default: "
                        "the study's); processes given different ones can run at once")
    p.add_argument("--study", choices=tuple(STUDIES), default="width",
                   help="width: the d̂ = 0.03 plain-barrier sources on the (d̂, h) crossing; "
                        "small-dhat: the smooth barrier's d̂ ≤ 0.01 sources at d̂ = 0.01, "
                        "0.003")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
