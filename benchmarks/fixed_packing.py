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

Variants already in ``output/fixed_packing/fixed_packing.json`` are kept (the run resumes).
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI
from scipy.spatial import Delaunay

from hydrogel_dolfinx.analysis.shear import PackingStrain, shear_modulus_linear, shear_modulus_step
from hydrogel_dolfinx.analysis.statistics import tangent_states
from hydrogel_dolfinx.cli import parse_seeds
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.monolith import compression_modulus
from hydrogel_dolfinx.protocols.ensemble import launch
from hydrogel_dolfinx.solver.minimiser import DomainError

OUT = Path("benchmarks/output/fixed_packing")
N_SIDE, N_OMEGA = 4, 1 / 133
SOURCE_H = 0.05
LEVELS = {"low": 1.73, "high": None}  # φ of the snapshot (Π ≈ 2), or the final state (Π ≈ 6)
TARGET = 6.0
VARIANTS = {  # name -> (h, degree, interior spacing)
    "h0.15": (0.15, 1, None), "h0.10": (0.10, 1, None), "h0.07": (0.07, 1, None),
    "h0.05": (0.05, 1, None), "P2_h0.10": (0.10, 2, None), "uniform_h0.10": (0.10, 1, 0.10),
}
SPACING_SERIES = ("h0.10", "h0.07", "h0.05")
RELAX_BUDGET = 400  # Newton iterations to relax a carried state (the protocol's long budget)
P2_BUDGET = 100  # P2: the carried state folds a surface element (benchmarks/savings.py)
PRESSURE_TOL = 1e-4  # |Π/Π_source − 1|: far below the differences studied (≥ 0.1 %)
MATCH_STEPS = 8


def source_run(seed: int) -> Path:
    return launch(OUT / "sources", N_SIDE, "1/133", seed, TARGET, name=f"h0.05_seed{seed}",
                  extra=["--surface-spacing", str(SOURCE_H), "--contact-range", "6",
                         "--snapshots", str(LEVELS["low"])])


def config(seed: int, h: float, degree: int, interior) -> PackingConfig:
    return PackingConfig(n=N_SIDE, seed=seed, n_omega=N_OMEGA, surface_spacing=h,
                         contact_range=6.0, degree=degree, interior_spacing=interior)


def carry(source: PackingModel, target: PackingModel) -> np.ndarray:
    """Displacement of ``target`` that puts its nodes where ``source``'s material is:
    piecewise-linear interpolation over each particle's dry nodes. A node outside the
    source's (convex) dry polygon, between the chords of another polygon, takes the value at
    its projection on the nearest polygon edge (linear along the edge: a nearest-node value
    would flatten the stretched surface layer)."""
    Xs, us = source.X, source.positions() - source.X
    Xt = target.X
    u = np.empty_like(Xt)
    for k in range(source.packing.n_particles):
        s, t = source.particle_of_dof == k, target.particle_of_dof == k
        shift = source.packing.centers[k] - target.packing.centers[k]
        u[t] = _interpolate_extend(Xs[s], us[s], Xt[t] + shift) + shift
    return u.ravel()


def _interpolate_extend(X: np.ndarray, values: np.ndarray, points: np.ndarray) -> np.ndarray:
    tri = Delaunay(X)
    simplex = tri.find_simplex(points)
    inside = simplex >= 0
    out = np.empty((len(points), values.shape[1]))
    T = tri.transform[simplex[inside]]
    b = np.einsum("pij,pj->pi", T[:, :2, :], points[inside] - T[:, 2, :])
    bary = np.column_stack([b, 1.0 - b.sum(axis=1)])
    out[inside] = np.einsum("pi,pij->pj", bary, values[tri.simplices[simplex[inside]]])
    if not inside.all():  # projection on the nearest hull edge (the hull is the polygon)
        a, e = X[tri.convex_hull[:, 0]], X[tri.convex_hull[:, 1]]
        p = points[~inside][:, None, :]
        t = np.clip(np.einsum("pej,ej->pe", p - a, e - a) / np.sum((e - a) ** 2, axis=1),
                    0.0, 1.0)
        gap = np.linalg.norm(a + t[..., None] * (e - a) - p, axis=2)
        edge = np.argmin(gap, axis=1)
        w = t[np.arange(len(edge)), edge][:, None]
        out[~inside] = ((1 - w) * values[tri.convex_hull[edge, 0]]
                        + w * values[tri.convex_hull[edge, 1]])
    return out


def match_pressure(model: PackingModel, target: float, tol: float = PRESSURE_TOL):
    """Rescale the cell (each trial an equilibrium) until Π = target; the secant on ln L
    starts from the monolith's slope dΠ/d ln L = −2K."""
    result = model.equilibrate()
    iterations = result.iterations
    lnL, p = [0.0], [model.observables()["pressure"] if result.converged else np.nan]
    for _ in range(MATCH_STEPS):
        if not result.converged or abs(p[-1] / target - 1.0) <= tol:
            break
        if len(p) == 1:
            m = model.observables()
            J = model.config.j0 / m["phi"]
            slope = -2.0 * float(compression_modulus(J, model.config.n_omega))
        else:
            slope = (p[-1] - p[-2]) / (lnL[-1] - lnL[-2])
        step = (target - p[-1]) / slope
        model.deform_affine([np.exp(step)] * 2)
        lnL.append(lnL[-1] + step)
        result = model.equilibrate()
        iterations += result.iterations
        p.append(model.observables()["pressure"] if result.converged else np.nan)
    converged = result.converged and abs(p[-1] / target - 1.0) <= tol
    return converged, iterations, len(p) - 1, int(result.reason)


def measure_variant(source: PackingModel, seed: int, name: str) -> dict:
    h, degree, interior = VARIANTS[name]
    return measure_carried(source, config(seed, h, degree, interior),
                           RELAX_BUDGET if degree == 1 else P2_BUDGET)


def measure_carried(source: PackingModel, cfg: PackingConfig, budget: int,
                    stretch: float = 0.0, keep: list | None = None) -> dict:
    """``source``'s state carried to the mesh of ``cfg``, brought to the source's Π and
    measured (μ by both routes, the cost of each part, network and stability checks).
    ``stretch``: ln L of an affine expansion applied first, so that every mesh, the
    source's own included, starts the same distance from equilibrium (the relax time is
    then a like-for-like cost). ``keep``: the model is appended to it (to carry on from)."""
    model = PackingModel(cfg, MPI.COMM_SELF)
    if keep is not None:
        keep.append(model)
    model.set_state(carry(source, model), source.box)
    if stretch:
        model.deform_affine([np.exp(stretch)] * 2)
    model.solver.max_it = budget
    t0 = time.perf_counter()
    try:
        converged, iterations, rescales, reason = match_pressure(
            model, source.observables()["pressure"])
    except DomainError as err:  # the carry itself inverted an element: no start on this mesh
        converged, iterations, rescales, reason = False, 0, 0, f"DomainError: {err}"
    relax = time.perf_counter() - t0
    out = {"dofs": int(model.V.dofmap.index_map.size_global * 2), "converged": converged,
           "iterations": iterations, "rescales": rescales, "relax_s": relax, "reason": reason}
    if not converged:
        return out
    out["negative_eigenvalues"] = model.negative_eigenvalues()
    out["same_network"] = model.contact.contacts() == source.contact.contacts()
    m = model.observables()
    t0 = time.perf_counter()
    mu_linear = shear_modulus_linear(PackingStrain(model)).mu
    out["mu_linear_s"] = time.perf_counter() - t0
    try:  # the ε-step can set off a rearrangement that finds no sheared equilibrium
        mu_step = shear_modulus_step(PackingStrain(model), 1e-4).mu
    except RuntimeError as err:
        mu_step, out["mu_step_error"] = float("nan"), str(err)
    out.update(mu_linear=mu_linear, mu_step=mu_step, pressure=m["pressure"], phi=m["phi"],
               skin_fraction=m["skin_fraction"], n_contacts=m["n_contacts"])
    return out


def richardson(values: list[float], h=None) -> tuple[float, float]:
    """(limit, order) from three levels of about equal ratio (default: h = 0.1, 0.07, 0.05)."""
    h = np.array([VARIANTS[n][0] for n in SPACING_SERIES] if h is None else h)
    f = np.asarray(values)
    d1, d2 = f[0] - f[1], f[1] - f[2]
    if d1 * d2 <= 0 or abs(d2) < 1e-14:
        return float("nan"), float("nan")
    # equal ratio h1/h2 ≈ h2/h3 ≈ 1.4: p from d1/d2 = r^p
    r = np.sqrt((h[0] / h[1]) * (h[1] / h[2]))
    p = np.log(d1 / d2) / np.log(r)
    return float(f[2] - d2 / ((h[1] / h[2]) ** p - 1.0)), float(p)


def source_states(path: Path, seed: int, done: dict, out: dict):
    """Each level's source equilibrium of the run ``path``, with its entry in ``out``
    (holding the variants already in ``done``): yields (key, entry, source)."""
    for level, phi in LEVELS.items():
        state = None if phi is None else path / "snapshots" / f"phi_{phi:.3f}.npz"
        source = PackingModel.from_run(path, state=state, comm=MPI.COMM_SELF)
        if not source.equilibrate().converged:
            raise RuntimeError(f"source seed {seed} {level} is not an equilibrium")
        key = f"seed{seed}_{level}"
        entry = out[key] = {"variants": dict(done.get(key, {}).get("variants", {}))}
        entry["pressure"] = source.observables()["pressure"]
        yield key, entry, source


def pending(key: str, entry: dict, names, redo_failed: bool):
    """The variants of ``names`` still to run: (name, the failed earlier result or None)."""
    for name in names:
        old = entry["variants"].get(name)
        if old is not None and (old.get("converged") or not redo_failed):
            continue
        print(f"{key}: {name} ...", flush=True)
        yield name, old


def seed_results(seed: int, done: dict, redo_failed: bool = False) -> dict:
    """The entries ``seed<seed>_<level>`` of the results: ``done``'s, plus every variant
    missing there (and, with ``redo_failed``, every one that did not converge)."""
    out = {}
    for key, entry, source in source_states(source_run(seed), seed, done, out):
        for name, _ in pending(key, entry, VARIANTS, redo_failed):
            entry["variants"][name] = measure_variant(source, seed, name)
    return out


def run(seeds, results: dict, redo_failed: bool = False, workers: int = 1) -> dict:
    return run_seeds(seeds, results, OUT / "fixed_packing.json", source_run, seed_results,
                     redo_failed, workers)


def run_seeds(seeds, results: dict, saved: Path, source_run, seed_results,
              redo_failed: bool = False, workers: int = 1) -> dict:
    """``seed_results`` for every seed, ``workers`` seeds at a time (each ``source_run`` is
    its own compression process, each seed's variants one more process); the table is saved
    to ``saved`` after each seed, so a stopped run resumes."""

    def save(entries):
        results.update(entries)
        saved.write_text(json.dumps(results, indent=1, default=float))

    if workers == 1:
        for seed in seeds:
            save(seed_results(seed, results, redo_failed))
        return results
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
    from multiprocessing import get_context

    with ThreadPoolExecutor(workers) as pool:  # the sources first: the bulk of the work
        list(pool.map(source_run, seeds))
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        jobs = {pool.submit(seed_results, seed, results, redo_failed): seed for seed in seeds}
        for job in as_completed(jobs):
            try:  # one failing seed must not lose the others' results
                save(job.result())
            except Exception as err:  # noqa: BLE001 - reported, and the run goes on
                print(f"seed {jobs[job]} failed: {type(err).__name__}: {err}", flush=True)
    return results


def _tangent(r: dict) -> bool:
    """μ of this state is a tangent modulus: both routes agree (the criterion of
    :func:`hydrogel_dolfinx.ensemble.tangent_states`); near a fold the linear response
    picks up a soft mode and is no modulus of a finite strain."""
    return bool(tangent_states({"mu_linear": np.array([r.get("mu_linear", np.nan)]),
                                "mu_step": np.array([r.get("mu_step", np.nan)])})[0])


def error_summary(results: dict, names=tuple(VARIANTS), reference: str = "h0.05") -> list[str]:
    """Each variant's μ error against ``reference`` over the states carried (all, then per Π
    level): the figure a resolution must be judged by, since one state's error moves with
    its soft modes. Only states where μ is a tangent modulus on both meshes count; the
    others are counted apart."""
    lines = ["| variant | states | converged | not tangent | dofs | cost (s): relax + μ, "
             "mean | μ err, mean ± s.e. | mean abs. μ err | largest abs. μ err |",
             "|---" * 9 + "|"]
    for name in names:
        for level in (None, *LEVELS):
            errors, cost, dofs, total, skipped = [], [], [], 0, 0
            for key, entry in results.items():
                r, ref = entry["variants"].get(name), entry["variants"].get(reference, {})
                if r is None or "mu_linear" not in ref or (
                        level is not None and not key.endswith(level)):
                    continue
                total += 1
                dofs.append(r["dofs"])
                if r.get("converged") and not (_tangent(r) and _tangent(ref)):
                    skipped += 1
                elif r.get("converged"):
                    errors.append(r["mu_linear"] / ref["mu_linear"] - 1.0)
                    if "carried_from" not in r:  # a shorter start: not a like-for-like cost
                        cost.append(r["relax_s"] + r["mu_linear_s"])
            if not total:
                continue
            e = np.asarray(errors)
            stats = "| | |"
            if e.size:
                se = f"{e.std(ddof=1) / np.sqrt(e.size):.2%}" if e.size > 1 else "—"
                stats = (f"{e.mean():+.2%} ± {se} | {np.abs(e).mean():.2%} | "
                         f"{np.abs(e).max():.2%} |")
            states = "all" if level is None else f"Π ≈ {'2' if level == 'low' else '6'}"
            lines.append(f"| {name if level is None else ''} | {states} | "
                         f"{e.size + skipped} of {total} | {skipped} | {np.mean(dofs):.0f} | "
                         f"{np.mean(cost) if cost else np.nan:.1f} | {stats}")
    return lines


def _reason_name(reason) -> str:
    from petsc4py import PETSc

    if isinstance(reason, str):  # not a SNES outcome (the start was outside the domain)
        return reason.split(":")[0]
    names = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if k.isupper()}
    return names.get(reason, f"reason {reason}")


def by_seed(results: dict) -> dict:
    """The entries by seed, then level (workers finish seeds in any order)."""
    return dict(sorted(results.items(), key=lambda kv: (
        int(kv[0].split("_")[0].removeprefix("seed")), list(LEVELS).index(kv[0].split("_")[1]))))


def state_lines(key: str, entry: dict, reference: str = "h0.05", series=SPACING_SERIES,
                h=None) -> list[str]:
    """The table of one state: every variant, with its μ error against ``reference`` and
    against the Richardson limit of ``series`` (spacings ``h``)."""
    v = entry["variants"]
    limit, order = richardson([v.get(n, {}).get("mu_linear", np.nan) for n in series], h)
    ref = v.get(reference, {}).get("mu_linear", np.nan)
    lines = [f"### {key.replace('_', ', ')}: Π = {entry['pressure']:.2f} NkT "
             f"(μ limit {limit:.4f}, observed order {order:.2f})", "",
             "| variant | dofs | its (rescales) | relax (s) | μ (s) | same network | "
             f"neg. eig. | Π | φ | skin | μ linear | μ step | μ err vs {reference} | "
             "μ err vs limit |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in v.items():
        if not r.get("converged"):
            lines.append(f"| {name} | {r['dofs']} | {r['iterations']} | "
                         f"{r['relax_s']:.1f} | not converged: "
                         f"{_reason_name(r.get('reason'))} | | | | | | | | | |")
            continue
        mu = r["mu_linear"]
        lines.append(
            f"| {name} | {r['dofs']} | {r['iterations']} ({r['rescales']}) | "
            f"{r['relax_s']:.1f} | "
            f"{r['mu_linear_s']:.2f} | {'yes' if r['same_network'] else 'NO'} | "
            f"{r['negative_eigenvalues']} | {r['pressure']:.4f} | {r['phi']:.4f} | "
            f"{r['skin_fraction']:.4f} | {mu:.4f} | {r['mu_step']:.4f} | "
            f"{abs(mu / ref - 1):.2%} | {abs(mu / limit - 1):.2%} |")
    return [*lines, ""]


def report(results: dict) -> Path:
    results = by_seed(results)
    lines = [f"N = 16, NΩ = 1/133, R = 6h, the h = 0.05 equilibrium carried to every mesh; "
             f"machine {platform.node()}. Error columns: relative to h = 0.05 and to the "
             "Richardson limit of h = 0.1, 0.07, 0.05 (μ: linear response).", "",
             "### Every state: μ against h = 0.05", "", *error_summary(results), ""]
    for key, entry in results.items():
        lines += state_lines(key, entry)
    return write_report(OUT / "fixed_packing.md", lines, _figure, results)


def write_report(path: Path, lines: list[str], figure, results: dict) -> Path:
    """The table ``path`` and its figure (``figure(results)``, saved beside it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    figure(results)
    return path


def _figure(results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for key, entry in results.items():
        v = entry["variants"]
        ref = v["h0.05"].get("mu_linear", np.nan)
        names = [n for n in ("h0.15", "h0.10", "h0.07") if "mu_linear" in v[n]]
        h = [VARIANTS[n][0] for n in names]
        err = [abs(v[n]["mu_linear"] / ref - 1) for n in names]
        cost = [v[n]["relax_s"] + v[n]["mu_linear_s"] for n in names]
        line, = ax1.loglog(h, err, "o-", label=key.replace("_", ", "))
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
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    ax1.set_xticks([0.07, 0.1, 0.15])
    for ax in (ax1, ax2):
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax1.set_xlabel("surface spacing h (R = 6h)")
    ax2.set_xlabel("wall s: equilibria at the source's Π + μ (linear response)")
    ax1.legend(fontsize=8, title="○ P1 graded, □ P2, △ uniform", title_fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT / "fixed_packing.png", dpi=120)
    plt.close(fig)


def arguments(doc: str, redo_help: str) -> argparse.ArgumentParser:
    """The options every fixed-state study takes."""
    p = argparse.ArgumentParser(description=doc.split("\n")[0])
    p.add_argument("--seeds", default="1-12", help="range a-b or comma list")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--redo-failed", action="store_true", help=redo_help)
    p.add_argument("--workers", type=int, default=1, help="seeds at a time (processes)")
    return p


def main(argv=None) -> int:
    p = arguments(__doc__, "rerun only the variants that did not converge in the saved results")
    a = p.parse_args(argv)
    if MPI.COMM_WORLD.size != 1:
        raise SystemExit("benchmarks/fixed_packing.py runs serially")
    OUT.mkdir(parents=True, exist_ok=True)
    saved = OUT / "fixed_packing.json"
    results = json.loads(saved.read_text()) if saved.exists() else {}
    if not a.report_only:
        results = run(parse_seeds(a.seeds), results, a.redo_failed, a.workers)
    print(report(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
