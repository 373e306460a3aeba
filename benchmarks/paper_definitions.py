r"""The paper's facet and centroid measures read every reasonable way, on the same states.

The paper defines slip, facet strain and the centroid strain in words; each admits several
readings, and the amplitudes A (ω = A ε sin 2θ), B (ε_L = B ε cos 2θ) and the Delaunay spread
depend on which. On the snapshots (φ ≈ 1.5, 1.9, 2.1) of 36-particle compressions
(NΩ = 1/20 and 1/133, seeds 1 and 2, coarse mesh, no μ during compression), one shear step
ε = 1e-4 per state, then:

* **slip ω** of a facet (k, l), Δ⟨δu⟩ the jump of the side means along the facet tangent t:
  ``normal`` Δ⟨δu⟩ / n·Δc (the package's; Δc the centroid separation), ``distance``
  Δ⟨δu⟩ / |Δc|, ``raw`` Δ⟨δu⟩ / 1 (the jump in dry small-radius units), ``centroid``
  t·Δδc / n·Δc (the particles' rigid motion, the centroid increments δc), ``no-skin``
  (Δ⟨δu⟩ − t·E·Δm) / n·Δc (the affine shear of the skin gap between the side means m
  removed: it is not slip);
* **facet strain ε_L**: ``own ends`` between the end nodes of the facet's own two sides,
  ``vertices`` between network vertices (the package's: the mean of all facet ends meeting
  there), ``junction nodes`` between one surface node per vertex; each fitted plainly and
  weighted by facet length;
* **Delaunay spread** of the centroid strain (G_xx − G_yy)/2ε: standard deviation, median
  absolute deviation (MAD), half the interquartile range, min and max, area-weighted s.d.;
  on the plain periodic Delaunay triangulation of the centroids and on the contact network's
  triangles (three mutually touching particles);
* **the centroid increment**: ``exact`` (the first variation of the J-weighted centroid, the
  package's), ``j-weighted`` (∫ δu J / ∫ J: what earlier versions used, dropping the
  ∫ (x − c) δJ term) and ``dry`` (the dry-mass centroid ∫ x dX / A_dry and its increment).

Fits use the facets whose two ends are junctions; A and B are pooled per NΩ over the states
whose μ routes agree (tangent states), with 95 % intervals.

    python benchmarks/paper_definitions.py [RUN ...] [--phis 1.5,1.9,2.1]
    python benchmarks/paper_definitions.py --report-only

The runs (``hydrogel-dolfinx compress --n 6 --resolution coarse --no-shear``, the 1/20 ones
on to Π ≈ 9 for ``paper_solver.py``; :func:`make_runs`) are made in
``output/paper_definitions/runs`` when missing (resumable). Raw results: per state the
scalars and, per fitted facet, θ, L and every ω and ε_L
(``benchmarks/data/paper_definitions.json``).
"""

from __future__ import annotations

from pathlib import Path

import harness
import numpy as np

NAME = "paper_definitions"
OUT = harness.OUTPUT / NAME
EPS = 1e-4
N_OMEGAS = ("1/20", "1/133")
SEEDS = (1, 2)
# the 1/20 runs go on to Π ≈ 9 for the solver study (paper_solver.py)
TARGETS = {"1/20": ["--target-pressure", "9.2", "--snapshots", "1.5,1.9,2.1,2.73"],
           "1/133": ["--target-phi", "2.12", "--snapshots", "1.5,1.9,2.1"]}
SLIPS = ("normal", "distance", "raw", "centroid", "no-skin")
STRETCHES = ("own ends", "vertices", "junction nodes")
CENTROIDS = ("exact", "j-weighted", "dry")
SPREADS = ("sd", "mad", "iqr/2", "min", "max", "sd_area")


def run_path(n_omega: str, seed: int) -> Path:
    return OUT / "runs" / f"n6_nomega{n_omega.split('/')[1]}_seed{seed}"


def make_runs(workers: int = 2) -> list[Path]:
    """The 36-particle compressions (resumable processes)."""
    from concurrent.futures import ThreadPoolExecutor

    from hydrogel_dolfinx.protocols.ensemble import launch

    def one(job):
        n_omega, seed = job
        path = run_path(n_omega, seed)
        extra = ["--resolution", "coarse", "--no-shear", *TARGETS[n_omega]]
        # the target given here is the pressure one; a φ target replaces it
        return launch(path.parent, 6, n_omega, seed, 1e9 if "--target-phi" in extra else 9.2,
                      extra=extra, name=path.name)

    with ThreadPoolExecutor(workers) as pool:
        paths = list(pool.map(one, [(w, s) for s in SEEDS for w in N_OMEGAS]))
    harness.check_runs(paths)
    return paths


def spread(values, area=None) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    out = {"sd": float(v.std()), "mad": float(np.median(np.abs(v - med))),
           "iqr/2": float(0.5 * (q3 - q1)), "min": float(v.min()), "max": float(v.max()),
           "mean": float(v.mean()), "median": float(med)}
    if area is not None:
        a = np.asarray(area, dtype=float)
        m = float(a @ v / a.sum())
        out["sd_area"] = float(np.sqrt(a @ (v - m) ** 2 / a.sum()))
        out["mean_area"] = m
    return out


def measure_state(path: Path, state: Path) -> dict:
    """Every reading of one snapshot (module docstring)."""
    import json

    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.centroids import delaunay_strain, periodic_delaunay
    from hydrogel_dolfinx.analysis.facets import contact_triangles
    from hydrogel_dolfinx.analysis.fields import centroid_increments, particle_centroids
    from hydrogel_dolfinx.analysis.shear import shear_columns
    from hydrogel_dolfinx.analysis.state import analyse_state, junction_node_stretch
    from hydrogel_dolfinx.model import PackingModel

    with np.load(state) as f:
        row = json.loads(str(f["row"]))
    model = PackingModel.from_run(path, state=state, comm=MPI.COMM_SELF)
    mu = shear_columns(model, EPS, float("nan"))
    a = analyse_state(model, EPS)
    k = a.kinematics
    fit = a.both_junctions
    rc = model.contact.facet_partners()[1]
    strain_E = a.dbox / a.box
    slips = {
        "normal": k["omega"],
        "distance": k["jump"] / k["distance"],
        "raw": k["jump"],
        "centroid": k["omega_centroid"],
        "no-skin": (k["jump"] - k["gap_jump"]) / k["separation"],
    }
    stretches = {
        "own ends": k["eps_L"],
        "vertices": k["eps_L_vertex"],
        "junction nodes": junction_node_stretch(a.facets, a.x, a.du, a.owner, a.box, a.dbox,
                                                rc),
    }
    # the Delaunay strain for each centroid definition (positions and increments alike)
    delaunay = {}
    for definition in CENTROIDS:
        c = particle_centroids(model, dry=definition == "dry")
        dc = centroid_increments(model, a.increment, definition)
        tri, img = periodic_delaunay(c, a.box)
        d = delaunay_strain(c, dc, a.box, EPS, tri, img, a.dbox)
        delaunay[definition] = spread(d["strain"], d["area"])
    tri, img = contact_triangles(a.facets, a.x, a.centroids, a.box)
    contact = {"triangles": int(tri.shape[0])}
    if tri.shape[0]:
        d = delaunay_strain(a.centroids, a.d_centroids, a.box, EPS, tri, img, a.dbox)
        contact.update(spread(d["strain"], d["area"]))
        contact["area_fraction"] = float(d["area"].sum() / np.prod(a.box))
    model.close()
    return {
        "phi": float(a.measurement["phi"]), "pressure": float(a.measurement["pressure"]),
        "snapshot_phi": float(row["phi"]), "mu_linear": mu["mu_linear"],
        "mu_step": mu["mu_step"], "tangent": harness.is_tangent(mu),
        "n_facets": len(a.facets), "n_fit": int(fit.sum()), "strain": strain_E.tolist(),
        "facets": {"theta": a.theta[fit].tolist(), "length": k["length"][fit].tolist(),
                   **{f"omega {n}": (v[fit] / EPS).tolist() for n, v in slips.items()},
                   **{f"eps_L {n}": (v[fit] / EPS).tolist() for n, v in stretches.items()}},
        "delaunay": delaunay, "contact_triangles": contact,
    }


def run(args) -> None:
    import json

    paths = [Path(p) for p in args.runs] if args.runs else make_runs(args.workers)
    phis = [float(v) for v in args.phis.split(",")]
    data = harness.read_data(NAME, required=False) or {"states": {}}
    for path in paths:
        cfg = json.loads((path / "run.json").read_text())["parameters"]["config"]
        for state in sorted((path / "snapshots").glob("phi_*.npz")):
            if not any(abs(float(state.stem[4:]) - p) < 1e-9 for p in phis):
                continue
            key = f"{path.name}/{state.stem}"
            if key in data["states"]:
                continue
            print(f"{key} ...", flush=True)
            entry = measure_state(path, state)
            entry.update(n_omega=f"1/{round(1 / cfg['n_omega'])}", seed=cfg["seed"],
                         n_particles=cfg["n"] ** 2)
            data["states"][key] = entry
            harness.write_data(NAME, data)  # each state is minutes: keep what is done


# -- the report ------------------------------------------------------------------------------
def _pooled(states: list[dict], key: str, basis: str, weighted: bool) -> str:
    from hydrogel_dolfinx.analysis.facets import fit_amplitude

    theta = np.concatenate([s["facets"]["theta"] for s in states])
    y = np.concatenate([s["facets"][key] for s in states])
    w = np.concatenate([s["facets"]["length"] for s in states]) if weighted else None
    amp, half, n = fit_amplitude(theta, y, basis, weights=w)
    return f"{amp:.3f} ± {half:.3f} ({n})"


def _groups(data: dict) -> dict[str, list[dict]]:
    groups: dict = {}
    for s in data["states"].values():
        if s["tangent"]:
            groups.setdefault(s["n_omega"], []).append(s)
    return dict(sorted(groups.items(), key=lambda kv: N_OMEGAS.index(kv[0])))


def _ordered(data: dict) -> list[dict]:
    return sorted(data["states"].values(),
                  key=lambda s: (N_OMEGAS.index(s["n_omega"]), s["seed"], s["phi"]))


def _state_rows(data: dict) -> list[list]:
    from hydrogel_dolfinx.analysis.facets import fit_amplitude

    rows = []
    for s in _ordered(data):
        f = s["facets"]
        amps = [fit_amplitude(f["theta"], f[f"omega {n}"], "sin")[0] for n in SLIPS]
        bs = [fit_amplitude(f["theta"], f[f"eps_L {n}"], "cos")[0] for n in STRETCHES]
        rows.append([s["n_omega"], s["seed"], f"{s['phi']:.3f}", f"{s['pressure']:.2f}",
                     f"{s['mu_linear']:.3f}", "yes" if s["tangent"] else "**no**", s["n_fit"],
                     *(f"{v:.2f}" for v in amps), *(f"{v:.2f}" for v in bs)])
    return rows


def _spread_rows(data: dict) -> list[list]:
    rows = []
    for s in _ordered(data):
        d, ct = s["delaunay"]["exact"], s["contact_triangles"]
        cells = [f"{d[m]:.3f}" for m in SPREADS]
        contact = ([f"{ct['triangles']} ({ct['area_fraction']:.2f})",
                    *(f"{ct[m]:.3f}" for m in ("sd", "mad", "iqr/2"))] if ct["triangles"]
                   else ["0", "—", "—", "—"])
        rows.append([s["n_omega"], s["seed"], f"{s['phi']:.3f}", *cells, *contact,
                     *(f"{s['delaunay'][c]['sd']:.3f}" for c in CENTROIDS[1:])])
    return rows


def _mean_spreads(data: dict) -> list[list]:
    """Each spread measure averaged over the tangent states, per triangulation."""
    states = [s for s in data["states"].values() if s["tangent"]]
    rows = []
    for label, get in (("Delaunay, exact δc", lambda s: s["delaunay"]["exact"]),
                       ("Delaunay, J-weighted δc", lambda s: s["delaunay"]["j-weighted"]),
                       ("Delaunay, dry centroids", lambda s: s["delaunay"]["dry"]),
                       ("contact triangles", lambda s: s["contact_triangles"])):
        vals = [get(s) for s in states if "sd" in get(s)]
        rows.append([label, len(vals),
                     *(harness.mean_se([v[m] for v in vals]).rsplit(" (", 1)[0]
                       for m in ("sd", "mad", "iqr/2", "sd_area"))])
    return rows


def _figure(groups: dict, path: Path) -> Path:
    fig = harness.figure(figsize=(11, 3.8))
    axes = fig.subplots(1, 3)
    from hydrogel_dolfinx.analysis.facets import fit_amplitude

    for i, (n_omega, states) in enumerate(groups.items()):
        theta = np.concatenate([s["facets"]["theta"] for s in states])
        length = np.concatenate([s["facets"]["length"] for s in states])
        for j, n in enumerate(SLIPS):
            y = np.concatenate([s["facets"][f"omega {n}"] for s in states])
            a, h, _ = fit_amplitude(theta, y, "sin")
            axes[0].errorbar(j + 0.15 * i, a, yerr=h, fmt="o", color=f"C{i}",
                             label=f"NΩ = {n_omega}" if j == 0 else None)
        for j, n in enumerate(STRETCHES):
            y = np.concatenate([s["facets"][f"eps_L {n}"] for s in states])
            for w, mk in ((None, "o"), (length, "s")):
                b, h, _ = fit_amplitude(theta, y, "cos", weights=w)
                axes[1].errorbar(j + 0.15 * i + (0.3 if w is not None else 0), b, yerr=h,
                                 fmt=mk, color=f"C{i}")
    axes[0].axhline(1.0, color="k", lw=0.6, ls=":")
    axes[0].set_xticks(range(len(SLIPS)), SLIPS, fontsize=7)
    axes[0].set(ylabel="slip amplitude A (95 % CI)")
    axes[0].legend(fontsize=7)
    axes[1].axhline(1.0, color="k", lw=0.6, ls=":")
    axes[1].set_xticks([j + 0.15 for j in range(len(STRETCHES))], STRETCHES, fontsize=7)
    axes[1].set(ylabel="facet strain amplitude B (o plain, □ L-weighted)")
    for i, (n_omega, states) in enumerate(groups.items()):
        phi = [s["phi"] for s in states]
        for m, mk in (("sd", "o"), ("mad", "s"), ("iqr/2", "^")):
            axes[2].plot(phi, [s["delaunay"]["exact"][m] for s in states], mk, color=f"C{i}",
                         label=f"{m}, NΩ = {n_omega}")
    axes[2].axhline(0.05, color="k", lw=0.6, ls=":", label="paper, ± 5 %")
    axes[2].set(xlabel="φ", ylabel="spread of the Delaunay strain / ε")
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    return harness.save_figure(fig, path)


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    groups = _groups(data)
    states = data["states"].values()
    lines = [f"{len(states)} states of {', '.join(sorted({str(s['n_particles']) for s in states}))}"
             f"-particle packings (coarse mesh), one shear step ε = {EPS:g} each; machine "
             f"{harness.machines_line(data)}.", "",
             "### Slip amplitude A and facet-strain amplitude B, pooled per NΩ "
             "(tangent states, facets with junctions at both ends)", ""]
    header = ["NΩ", "states", *(f"A: {n}" for n in SLIPS),
              *(f"B: {n}" for n in STRETCHES), *(f"B: {n}, L-weighted" for n in STRETCHES)]
    rows = []
    for n_omega, g in groups.items():
        rows.append([n_omega, len(g), *(_pooled(g, f"omega {n}", "sin", False) for n in SLIPS),
                     *(_pooled(g, f"eps_L {n}", "cos", False) for n in STRETCHES),
                     *(_pooled(g, f"eps_L {n}", "cos", True) for n in STRETCHES)])
    lines += harness.table(header, rows) + [""]
    lines += ["### Per state (fits on that state's facets)", "",
              *harness.table(["NΩ", "seed", "φ", "Π", "μ (linear)", "tangent", "facets fitted",
                              *(f"A {n}" for n in SLIPS), *(f"B {n}" for n in STRETCHES)],
                             _state_rows(data)), ""]
    lines += ["### Spread of the centroid strain / ε", "",
              "Means over the tangent states (± s.e.):", "",
              *harness.table(["triangulation", "states", "s.d.", "MAD", "IQR/2",
                              "area-weighted s.d."], _mean_spreads(data)), "",
              "Per state: the Delaunay triangulation with the exact centroid increments; the "
              "contact triangles (count, fraction of the cell they cover); the s.d. with the "
              "two other centroid definitions.", "",
              *harness.table(["NΩ", "seed", "φ", *(f"Delaunay {m}" for m in SPREADS),
                              "contact triangles (cover)", "contact sd", "contact MAD",
                              "contact IQR/2", "sd, J-weighted δc", "sd, dry centroids"],
                             _spread_rows(data)), ""]
    figure = _figure(groups, harness.output_dir(NAME) / f"{NAME}.png")
    lines += [f"![A, B and the spread by definition]({figure.name})", ""]
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force), figure]


def options(p) -> None:
    p.add_argument("runs", nargs="*", help="run folders (default: the 36-particle runs)")
    p.add_argument("--phis", default="1.5,1.9,2.1")
    p.add_argument("--workers", type=int, default=2)


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
