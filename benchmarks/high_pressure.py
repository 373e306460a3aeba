"""High pressure with the barrier contact: packings to Π = 30 NkT, and surfaces that fold.

N = 9 and 16, NΩ = 1/20, 1/133, 1/754, seeds 1–3 (`--seeds`), the default mesh, a barrier
contact law (`--contact barrier` or `smooth-barrier`, d̂ = 0.03, self-contact included),
compressed to Π = 30 NkT without μ. Per run: how far it got and why it stopped; the first
state with a self-contact (a surface folded onto itself: a crease) — its Π, φ and the largest
principal-stretch ratio λ₁/λ₂ of its cells — set against the neo-Hookean creasing threshold (a
surface crease forms at about 35 % compression, a principal-stretch ratio ≈ 2.4; Hong, Zhao &
Suo 2009). The figure draws the creased surface of the first run that has one.

    python benchmarks/high_pressure.py [--workers 2] [--seeds 1-3] [--sides 3,4]
                                       [--contact barrier|smooth-barrier] [--report-only]
    python benchmarks/high_pressure.py --seeds 1-2 --finished-only   # what is done so far

Runs in ``output/high_pressure/runs`` (resumable; the smooth barrier's are named
``smooth_…``); raw results (per state: Π, φ, λ₁/λ₂, self-contacts, iterations) in
``benchmarks/data/high_pressure.json``, merged run by run: measuring a subset keeps the rest.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import harness
import numpy as np

NAME = "high_pressure"
OUT = harness.OUTPUT / NAME
TARGET = 30.0
DHAT = 0.03
N_OMEGAS = ("1/20", "1/133", "1/754")
SIDES = (3, 4)
CREASE_RATIO = 2.4  # neo-Hookean surface creasing: λ₁/λ₂ ≈ 2.4 (35 % compression)
COLUMNS = ("pressure", "phi", "max_stretch_ratio", "self_contacts", "snes_iterations",
           "min_gap_over_dhat")


CONTACTS = {"barrier": "", "smooth-barrier": "smooth_"}  # law: prefix of its run names
LABELS = {"barrier": "barrier", "smooth-barrier": "smooth barrier"}


def _name(n: int, n_omega: str, seed: int, contact: str = "barrier") -> str:
    return f"{CONTACTS[contact]}n{n}_nomega{n_omega.replace('/', '_')}_seed{seed}"


def extra(contact: str) -> list[str]:
    """The options of one high-pressure compression, besides size, NΩ, seed and target."""
    return ["--contact", contact, "--barrier-width", str(DHAT), "--polish", "plain", "--no-shear",
            "--snapshots", ""]


def run(args) -> None:
    from hydrogel_dolfinx.analysis.statistics import load_run
    from hydrogel_dolfinx.cli import parse_seeds
    from hydrogel_dolfinx.protocols.ensemble import launch

    sides = [int(n) for n in args.sides.split(",")]
    jobs = [(n, w, s) for s in parse_seeds(args.seeds) for w in N_OMEGAS for n in sides]

    def one(job):
        n, n_omega, seed = job
        return launch(OUT / "runs", n, n_omega, seed, TARGET,
                      name=_name(n, n_omega, seed, args.contact), extra=extra(args.contact))

    interrupted = []
    if args.finished_only:  # what is on disk, nothing started or resumed
        paths = [OUT / "runs" / _name(*job, args.contact) for job in jobs]
        done = [(j, p) for j, p in zip(jobs, paths, strict=True) if (p / "run.json").exists()
                and load_run(p)["status"] != "running"]
        interrupted = [p.name for p in paths if p not in {q for _, q in done}]
        jobs, paths = [j for j, _ in done], [q for _, q in done]
    else:
        with ThreadPoolExecutor(args.workers) as pool:
            paths = list(pool.map(one, jobs))
        harness.check_runs(paths)
    data = harness.read_data(NAME, required=False) or {"runs": {}}
    data["left_out"] = sorted(set(data.get("left_out", [])) - {p.name for p in paths}
                              | set(interrupted))
    for (n, n_omega, seed), path in zip(jobs, paths, strict=True):
        r = load_run(path)
        data["runs"][path.name] = {
            "n": n, "n_omega": n_omega, "seed": seed, "contact": args.contact,
            "status": r["status"],
            "wall_s": r["info"].get("wall_s"),
            "columns": {k: r["columns"][k].tolist() for k in COLUMNS if k in r["columns"]}}
    every = [OUT / "runs" / name for name in data["runs"]]
    # the most distorted cell and the crease are read off the saved states: only runs whose
    # folders are here can be read, and a stored answer from a run that is not stays
    present = [p for p in every if (p / "run.json").exists()]
    worst = max(every, key=lambda p: harness.num(
        data["runs"][p.name]["columns"]["max_stretch_ratio"][-1]))
    if present and (worst in present or not data.get("distortion")):
        data["distortion"] = _distortion(data, present)
    harness.write_data(NAME, data)
    _crease_figure(data, present)


def _first_crease(run: dict) -> tuple[float, float, float] | None:
    c = {k: np.array([harness.num(v) for v in c_]) for k, c_ in run["columns"].items()}
    folded = np.flatnonzero(c["self_contacts"] > 0)
    if folded.size == 0:
        return None
    i = int(folded[0])
    return float(c["pressure"][i]), float(c["phi"][i]), float(c["max_stretch_ratio"][i])


def _crease_figure(data: dict, paths: list[Path]) -> Path | None:
    """The surface outlines of the first creased run's last state, around its self-contacts."""
    from mpi4py import MPI

    from hydrogel_dolfinx.model import PackingModel

    creased = [p for p in paths if _first_crease(data["runs"][p.name]) is not None]
    if not creased:
        return None
    model = PackingModel.from_run(creased[0], comm=MPI.COMM_SELF)
    kernel = model.contact.kernel
    x, rings = model.contact.x, model.contact.surface.rings
    act = kernel.active_pairs()
    same = kernel.owner[act[:, 0]] == kernel.owner[kernel.edges[act[:, 1], 0]]
    v = act[same, 0]
    centre = x[v].mean(axis=0)
    fig = harness.figure(figsize=(5, 5))
    ax = fig.subplots()
    for r in rings:
        p = x[np.r_[r, r[:1]]]
        ax.plot(p[:, 0], p[:, 1], "-", lw=0.8, color="0.2")
    ax.plot(x[v, 0], x[v, 1], "o", ms=3, color="tab:red", label="self-contact vertices")
    span = 1.5
    ax.set(xlim=(centre[0] - span, centre[0] + span), ylim=(centre[1] - span, centre[1] + span),
           aspect="equal", title=f"{creased[0].name}: a folded surface held by self-contact")
    ax.legend(fontsize=7)
    return harness.save_figure(fig, harness.output_dir(NAME) / "crease.png")


def _current_cells(model) -> tuple[np.ndarray, np.ndarray]:
    """(points, triangles) of the owned P1 cells in the current configuration."""
    V = model.u.function_space
    X = V.tabulate_dof_coordinates()[:, :2]
    points = X + model.u.x.array.reshape(-1, 2)
    n_cells = V.mesh.topology.index_map(2).size_local
    return points, np.array([V.dofmap.cell_dofs(c) for c in range(n_cells)])


def _distortion(data: dict, paths: list[Path]) -> dict | None:
    """The most distorted cell of all runs' last states: where it lies, and the figure of its
    neighbourhood (cells coloured by λ₁/λ₂, surfaces outlined, barrier pairs marked)."""
    from matplotlib.colors import LogNorm
    from mpi4py import MPI

    from hydrogel_dolfinx.model import PackingModel

    last = {p: data["runs"][p.name]["columns"]["max_stretch_ratio"][-1] for p in paths}
    path = max(last, key=lambda p: harness.num(last[p]))
    model = PackingModel.from_run(path, comm=MPI.COMM_SELF)
    ratios = model.probe.stretch_ratios()
    points, cells = _current_cells(model)
    worst = int(np.argmax(ratios))
    centre = points[cells[worst]].mean(axis=0)
    x, kernel = model.contact.x, model.contact.kernel
    touching = np.unique(kernel.active_pairs()[:, 0])
    depth = float(np.linalg.norm(x - centre, axis=1).min())  # from the nearest surface node
    nearest = int(np.argmin(np.linalg.norm(x - centre, axis=1)))
    fig = harness.figure(figsize=(5.5, 5))
    ax = fig.subplots()
    norm = LogNorm(1.0, max(ratios.max(), 1.01))
    box = np.asarray(model.box)
    for shift in np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)]) * box:
        tc = ax.tripcolor(points[:, 0] + shift[0], points[:, 1] + shift[1], cells,
                          facecolors=ratios, cmap="viridis", norm=norm)
        for r in model.contact.surface.rings:
            q = x[np.r_[r, r[:1]]] + shift
            ax.plot(q[:, 0], q[:, 1], "-", lw=0.6, color="w")
        ax.plot(x[touching, 0] + shift[0], x[touching, 1] + shift[1], ".", ms=2,
                color="tab:red", label=r"vertices within $\hat d$ of an edge"
                if not shift.any() else None)
    span = 1.0
    ax.set(xlim=(centre[0] - span, centre[0] + span), ylim=(centre[1] - span, centre[1] + span),
           aspect="equal", title=f"{path.name}, Π = "
           f"{harness.num(data['runs'][path.name]['columns']['pressure'][-1]):.1f}")
    fig.colorbar(tc, ax=ax, label="λ₁/λ₂ per cell")
    ax.legend(fontsize=7, loc="lower left")
    harness.save_figure(fig, harness.output_dir(NAME) / "distortion.png")
    h = model.config.surface_spacing
    out = {"run": path.name, "ratio": float(ratios[worst]), "depth_over_h": depth / h,
           "nearest_surface_node_in_contact": bool(nearest in set(touching.tolist())),
           "cells_above_crease_ratio": int((ratios > CREASE_RATIO).sum()),
           "cells": int(ratios.size)}
    model.close()
    return out


def _summary(data: dict) -> list[list]:
    """Per law, N and NΩ: how many runs reached the target, and the lowest Π where one stopped."""
    groups: dict = {}
    for r in data["runs"].values():
        key = (r.get("contact", "barrier"), r["n"] ** 2, r["n_omega"])
        groups.setdefault(key, []).append(r)
    rows = []
    for (contact, n, n_omega), runs in sorted(groups.items(), key=lambda kv: (
            list(CONTACTS).index(kv[0][0]), kv[0][1], N_OMEGAS.index(kv[0][2]))):
        reached = [max(harness.num(v) for v in r["columns"]["pressure"]) for r in runs]
        done = sum(r["status"] == "completed" for r in runs)
        stopped = [p for p, r in zip(reached, runs, strict=True) if r["status"] != "completed"]
        rows.append([LABELS[contact], n, n_omega, f"{done} of {len(runs)}",
                     f"{min(stopped):.2f}" if stopped else "—",
                     sum(_first_crease(r) is not None for r in runs)])
    return rows


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    rows = []
    for name, r in sorted(data["runs"].items(), key=lambda kv: (
            list(CONTACTS).index(kv[1].get("contact", "barrier")), kv[1]["seed"],
            N_OMEGAS.index(kv[1]["n_omega"]), kv[1]["n"])):
        c = {k: np.array([harness.num(v) for v in c_]) for k, c_ in r["columns"].items()}
        crease = _first_crease(r)
        above = np.nonzero(c["max_stretch_ratio"] > CREASE_RATIO)[0]
        rows.append([name, LABELS[r.get("contact", "barrier")], r["status"],
                     f"{c['pressure'].max():.2f}", f"{c['phi'].max():.4f}",
                     f"{c['max_stretch_ratio'].max():.2f}",
                     "never" if above.size == 0 else
                     f"{c['pressure'][above[0]]:.1f} ({c['phi'][above[0]]:.3f})",
                     "none" if crease is None else
                     f"Π = {crease[0]:.2f}, φ = {crease[1]:.4f}, λ₁/λ₂ = {crease[2]:.2f}",
                     f"{np.nanmin(c['min_gap_over_dhat']):.3f}",
                     f"{harness.num(r['wall_s']):.0f}"])
    lines = [f"Barrier contact laws (plain point–edge and smooth, d̂ = {DHAT:g}), default mesh, "
             f"to Π = {TARGET:g} NkT without μ; machine "
             f"{harness.machines_line(data)}. The neo-Hookean crease forms near "
             f"λ₁/λ₂ ≈ {CREASE_RATIO:g}.", "",
             "### Per law, size and NΩ", ""]
    lines += harness.table(["law", "N", "NΩ", f"reached Π = {TARGET:g}",
                            "lowest Π of a run that stopped", "runs with a self-contact"],
                           _summary(data)) + ["", "### Per run", ""]
    lines += harness.table(["run", "law", "status", "Π reached", "φ reached", "largest λ₁/λ₂",
                            f"first Π (φ) with a cell above λ₁/λ₂ = {CREASE_RATIO:g}",
                            "first self-contact", "smallest gap / d̂", "wall (s)"], rows) + [""]
    if data.get("left_out"):
        lines += [f"Not finished when these data were collected (left out): "
                  f"{', '.join(data['left_out'])}.", ""]
    d = data.get("distortion")
    if d:
        lines += [f"The most distorted cell of all last states ({d['run']}): λ₁/λ₂ = "
                  f"{d['ratio']:.2f}, {d['depth_over_h']:.2f} h from the nearest surface node, "
                  f"which {'is' if d['nearest_surface_node_in_contact'] else 'is not'} within "
                  f"d̂ of another surface; {d['cells_above_crease_ratio']} of {d['cells']} "
                  f"cells exceed λ₁/λ₂ = {CREASE_RATIO:g}.", ""]
    return [harness.write_report(harness.output_dir(NAME) / "high_pressure.md", lines,
                                 force=args.force)]


def options(p) -> None:
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seeds", default="1-3")
    p.add_argument("--sides", default=",".join(map(str, SIDES)),
                   help="particles per side, comma list (N = n²)")
    p.add_argument("--contact", choices=list(CONTACTS), default="barrier")
    p.add_argument("--finished-only", action="store_true",
                   help="collect the finished runs on disk; start or resume none")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
