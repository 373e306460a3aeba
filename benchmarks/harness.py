"""What every benchmark shares: paths, raw data, the report guard, and one copy of each rule.

A benchmark has two halves. ``run`` measures and merges its compact raw results into
``benchmarks/data/<name>.json`` (committed); ``report`` is a pure function of that file and
writes ``benchmarks/output/<name>/``. So a fresh clone regenerates every report without
measuring anything, and a report can never silently lose what it had:

* paths hang off this file, never off the working directory;
* a missing data file is an error (non-zero exit), never an empty section;
* :func:`write_report` refuses to replace a report with one that has fewer table rows or
  fewer sections (``--force`` accepts it on purpose);
* the rules that several reports apply — which μ is a tangent modulus, Richardson
  extrapolation, paired ratios, the exponent of a power law — exist here once.

The package's model classes are imported inside the functions that measure, so a report
(``--report-only``) needs no DOLFINx model and runs in seconds.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import math
import os
import platform
import re
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DATA = HERE / "data"
OUTPUT = HERE / "output"
ARCHIVE = HERE / "archive"
TANGENT_AGREE = 0.05  # μ routes within 5 %: the rule of analysis.statistics.tangent_states


class HarnessError(RuntimeError):
    """A benchmark cannot produce or keep its report; the message says what to do."""


# -- where things are ------------------------------------------------------------------------
def output_dir(name: str) -> Path:
    """``benchmarks/output/<name>``, created: the report, its figures and run folders."""
    path = OUTPUT / name
    path.mkdir(parents=True, exist_ok=True)
    return path


def data_path(name: str, suffix: str = ".json") -> Path:
    return DATA / f"{name}{suffix}"


def relative(path: Path) -> str:
    """``path`` as the repository names it (messages read the same from any directory)."""
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


# -- the machine -----------------------------------------------------------------------------
def machine() -> dict:
    """What the measurement ran on, stored with the raw data (the report prints it)."""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f
                       if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or platform.machine()
    return {"node": platform.node(), "cpu": cpu, "arch": platform.machine(),
            "cores": os.cpu_count(), "python": platform.python_version()}


def machine_line(m: dict) -> str:
    return f"{m['node']}, {m['cpu']}, {m['cores']} cores, Python {m['python']}"


def machines_line(data: dict) -> str:
    """The machine of a data file's last measurement, and those of its earlier ones (a file
    merged over sessions holds rows measured on each)."""
    line = machine_line(data["machine"])
    earlier = [machine_line(m) for m in data.get("earlier_machines", [])]
    return f"{line} (earlier rows: {'; '.join(earlier)})" if earlier else line


# -- raw data --------------------------------------------------------------------------------
def _clean(value):
    """NaN/inf → null and numpy scalars → Python: the files stay strict JSON."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_clean(v) for v in value.tolist()]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def read_data(name: str, required: bool = True) -> dict | None:
    """The raw results of benchmark ``name``; a missing file is an error (or None when
    ``required`` is False: a run that starts from nothing)."""
    path = data_path(name)
    if not path.exists():
        if not required:
            return None
        raise HarnessError(f"{relative(path)} is missing: its report is made from it. Measure "
                           f"it with `python benchmarks/{name}.py` (or restore it from git).")
    return json.loads(path.read_text())


def write_data(name: str, data: dict, source: str | None = None) -> Path:
    """Store the raw results (merged by the caller), stamped with this machine and date:
    the file says where its last measurement was made, and keeps the machines of the
    earlier ones (``earlier_machines``)."""
    now = machine()
    earlier = [m for m in [*data.get("earlier_machines", []), data.get("machine")]
               if m is not None and m != now]
    data = {"benchmark": name, **data,
            "source": source or f"measured by benchmarks/{name}.py, {time.strftime('%Y-%m-%d')}",
            "machine": now,
            "earlier_machines": [m for i, m in enumerate(earlier) if m not in earlier[:i]]}
    DATA.mkdir(parents=True, exist_ok=True)
    path = data_path(name)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(dumps(data) + "\n")
    tmp.replace(path)  # a stopped run never leaves half a file
    return path


@contextmanager
def locked(path: Path):
    """An exclusive lock on ``path`` (created) while the block runs."""
    with open(path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def update_data(name: str, change: Callable[[dict], None]) -> Path:
    """Read, ``change`` in place and store the raw results of ``name`` under a lock, so that
    processes measuring different parts of one benchmark keep each other's results."""
    DATA.mkdir(parents=True, exist_ok=True)
    with locked(data_path(name).with_suffix(".lock")):
        data = read_data(name, required=False) or {}
        change(data)
        return write_data(name, data)


def dumps(data: dict) -> str:
    """Strict JSON, one key per line, and each innermost list of numbers on one line: a row
    of numbers reads (and diffs) as one line."""
    text = json.dumps(_clean(data), indent=1, ensure_ascii=False, allow_nan=False)
    return re.sub(r"\[\s*([^\[\]{}\"]*?)\s*\]",
                  lambda m: "[" + ", ".join(v.strip() for v in m[1].split(",")) + "]"
                  if m[1].strip() else "[]", text)


def num(value) -> float:
    """A stored number as float (null → nan), for formatting and arithmetic."""
    return float("nan") if value is None else float(value)


# -- markdown --------------------------------------------------------------------------------
def row(cells: Iterable) -> str:
    """One markdown table row; an empty cell is written ``| |``."""
    return "|" + "|".join(f" {c} " if str(c) else " " for c in cells) + "|"


def table(header: Sequence[str], rows: Iterable[Iterable]) -> list[str]:
    return [row(header), "|" + "---|" * len(header), *(row(r) for r in rows)]


def _shape(text: str) -> tuple[int, int, list[str]]:
    """Table rows (separators excluded), their filled cells, and the headings of a text."""
    lines = text.splitlines()
    rows = [s for s in lines if s.startswith("|") and not set(s) <= set("|-: ")]
    cells = sum(1 for s in rows for c in s.strip().strip("|").split("|") if c.strip())
    return len(rows), cells, [s for s in lines if s.startswith("#")]


def write_report(path: Path, lines: Sequence[str], force: bool = False) -> Path:
    """Write a report, refusing to replace one with fewer table rows, fewer filled table
    cells (a run turned into "not run") or fewer sections: a lost raw file or a failed run
    must not shrink a committed report unnoticed."""
    text = "\n".join(lines).rstrip("\n") + "\n"
    path = Path(path)
    if path.exists() and not force:
        old_rows, old_cells, old_heads = _shape(path.read_text())
        new_rows, new_cells, new_heads = _shape(text)
        lost = [h for h in old_heads if h not in new_heads]
        what = []
        if new_rows < old_rows:
            what.append(f"{new_rows} table rows instead of {old_rows}")
        elif new_cells < old_cells:
            what.append(f"{new_cells} filled table cells instead of {old_cells}")
        if lost:
            more = f" and {len(lost) - 3} more" if len(lost) > 3 else ""
            what.append(f"{len(lost)} sections lost: {', '.join(lost[:3])}{more}")
        if what:
            raise HarnessError(f"refusing to overwrite {relative(path)}: the new report has "
                               f"{'; '.join(what)}. Pass --force to accept it.")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return path


def save_figure(fig, path: Path, dpi: int = 110) -> Path:
    """PNG without the software-version stamp: the same data draw the same bytes."""
    fig.savefig(path, dpi=dpi, metadata={"Software": None})
    return path


def figure(*args, **kwargs):
    """A matplotlib figure drawn off-screen (no pyplot state between benchmarks)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(*args, **kwargs)
    FigureCanvasAgg(fig)
    return fig


# -- the shared rules ------------------------------------------------------------------------
def tangent(mu_linear, mu_step) -> np.ndarray:
    """Which states' μ is a tangent modulus: both routes finite and within 5 %
    (:func:`hydrogel_dolfinx.analysis.statistics.tangent_states`, the ensemble's rule).
    Near a fold the strain step sets off a rearrangement and the linear response picks up
    a soft mode, so neither is the modulus of a finite strain there."""
    from hydrogel_dolfinx.analysis.statistics import tangent_states

    lin = np.atleast_1d(np.asarray(mu_linear, dtype=float))
    step = np.atleast_1d(np.asarray(mu_step, dtype=float))
    return tangent_states({"pressure": lin, "mu_linear": lin, "mu_step": step}, TANGENT_AGREE)


def is_tangent(result: dict | None) -> bool:
    """:func:`tangent` of one stored result (``mu_linear``, ``mu_step``; missing: False)."""
    result = result or {}
    return bool(tangent(num(result.get("mu_linear")), num(result.get("mu_step")))[0])


def mean_se(values) -> str:
    """``mean ± standard error (count)`` of the finite values; ``—`` if there are none."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if v.size == 0:
        return "—"
    se = v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else float("nan")
    return f"{v.mean():.4f} ± {se:.4f} ({v.size})"


def richardson(values: Sequence[float], h: Sequence[float]) -> tuple[float, float]:
    """(limit, observed order) from three levels h₁ > h₂ > h₃ of about equal ratio.

    The order p solves d₁/d₂ = r^p with d the successive differences and r the geometric
    mean of the two ratios; the limit is f₃ − d₂/((h₂/h₃)^p − 1). Differences of opposite
    sign (or none) have no limit: (nan, nan). A negative order (differences that grow) is
    returned as it is; whoever needs convergence tests ``order > 0``."""
    f = np.asarray(values, dtype=float)
    h = np.asarray(h, dtype=float)
    if f.shape != (3,) or h.shape != (3,):
        raise ValueError("richardson: three values at three spacings")
    d1, d2 = f[0] - f[1], f[1] - f[2]
    if not (d1 * d2 > 0) or abs(d2) < 1e-14:
        return float("nan"), float("nan")
    r = np.sqrt((h[0] / h[1]) * (h[1] / h[2]))
    p = np.log(d1 / d2) / np.log(r)
    return float(f[2] - d2 / ((h[1] / h[2]) ** p - 1.0)), float(p)


def paired_ratios(values: dict, reference: dict) -> np.ndarray:
    """``values[k] / reference[k] − 1`` for every key both have (finite only): pairs of the
    same seed or state, so the spread between packings largely cancels."""
    r = np.array([num(values[k]) / num(reference[k]) - 1.0 for k in values if k in reference],
                 dtype=float)
    return r[np.isfinite(r)]


def fit_exponent(x, y) -> float:
    """b of y ∝ x^b by least squares in log–log (finite, positive points; nan below two)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def check_runs(paths: Iterable[Path]) -> None:
    """Every compression launched ran: its run.json exists (a process that crashed before
    writing one is a failure; a run whose branch ended is a result, not a failure)."""
    missing = [p for p in paths if not (Path(p) / "run.json").exists()]
    if missing:
        logs = ", ".join(relative(p.parent / f"{p.name}.log") for p in missing)
        raise HarnessError(f"{len(missing)} compression run(s) did not start; see {logs}")


# -- the command line of every benchmark -----------------------------------------------------
def main(doc: str, run: Callable, report: Callable, options: Callable | None = None,
         argv=None) -> int:
    """``python benchmarks/<name>.py [--report-only] [--force] [options]``: ``run(args)``
    measures and stores (skipped with ``--report-only``), then ``report(args)`` writes the
    report from the stored data. A :class:`HarnessError` exits 2 with its message."""
    p = argparse.ArgumentParser(description=doc.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--report-only", action="store_true",
                   help="write the report from benchmarks/data only (measure nothing)")
    p.add_argument("--force", action="store_true",
                   help="replace the report even if it has fewer rows or sections")
    if options is not None:
        options(p)
    args = p.parse_args(argv)
    try:
        if not args.report_only:
            run(args)
        for path in report(args):
            print(relative(path))
    except HarnessError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


# -- fixed-state studies: one equilibrium carried to other meshes ----------------------------
# fixed_packing.py and fixed_range.py differ only in their meshes and sources; what they
# measure of a carried state, how they resume and how they tabulate is here.
LEVELS = ("low", "high")  # Π ≈ 2 (the snapshot at φ = 1.73) and Π ≈ 6 (the final state)
LOW_PHI = 1.73
RELAX_BUDGET = 400  # Newton iterations to relax a carried state (the protocol's long budget)
PRESSURE_TOL = 1e-4  # |Π/Π_source − 1|: far below the differences studied (≥ 0.1 %)


def reason_name(reason) -> str:
    """A SNES converged reason by its PETSc name (strings pass: a DomainError's message)."""
    if isinstance(reason, str):
        return reason
    from petsc4py import PETSc

    names = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if k.isupper()}
    return names.get(int(reason), f"reason {reason}")


def measure_carried(source, cfg, budget: int, stretch: float = 0.0,
                    keep: list | None = None) -> dict:
    """``source``'s state carried to the mesh of ``cfg`` (:func:`hydrogel_dolfinx.transfer.
    carry`), brought to the source's Π (:func:`~hydrogel_dolfinx.protocols.pressure.
    match_pressure`) and measured: μ by both routes, the cost of each part, network and
    stability checks. ``stretch``: ln L of an affine expansion applied first, so that every
    mesh, the source's own included, starts the same distance from equilibrium (the relax
    time is then a like-for-like cost). ``keep``: the model is appended to it."""
    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.shear import (
        PackingStrain,
        shear_modulus_linear,
        shear_modulus_step,
    )
    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.pressure import match_pressure
    from hydrogel_dolfinx.solver.items import DomainError
    from hydrogel_dolfinx.transfer import carry

    model = PackingModel(cfg, MPI.COMM_SELF)
    if keep is not None:
        keep.append(model)
    model.set_state(carry(source, model), source.box)
    if stretch:
        model.deform_affine([np.exp(stretch)] * 2)
    model.solver.max_it = budget
    t0 = time.perf_counter()
    try:
        m = match_pressure(model, source.observables()["pressure"], PRESSURE_TOL)
        converged, iterations, rescales, reason = (m.converged, m.iterations, m.rescales,
                                                   reason_name(m.reason))
    except DomainError as err:  # the carry itself inverted an element: no start on this mesh
        converged, iterations, rescales, reason = False, 0, 0, f"DomainError: {err}"
    out = {"dofs": int(model.V.dofmap.index_map.size_global * 2), "converged": converged,
           "iterations": iterations, "rescales": rescales,
           "relax_s": time.perf_counter() - t0, "reason": reason}
    if not converged:
        return out
    out["negative_eigenvalues"] = model.negative_eigenvalues()
    out["same_network"] = model.contact.contacts() == source.contact.contacts()
    obs = model.observables()
    t0 = time.perf_counter()
    out["mu_linear"] = shear_modulus_linear(PackingStrain(model)).mu
    out["mu_linear_s"] = time.perf_counter() - t0
    try:  # the ε-step can set off a rearrangement that finds no sheared equilibrium
        out["mu_step"] = shear_modulus_step(PackingStrain(model), 1e-4).mu
    except RuntimeError as err:
        out["mu_step"], out["mu_step_error"] = float("nan"), str(err)
    out.update(pressure=obs["pressure"], phi=obs["phi"], skin_fraction=obs["skin_fraction"],
               n_contacts=obs["n_contacts"])
    return out


def source_states(path: Path, seed: int, done: dict, out: dict):
    """Each level's source equilibrium of the run ``path``, with its entry in ``out``
    (holding the variants already in ``done``): yields (key, entry, source)."""
    from mpi4py import MPI

    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.compression import snapshot_name

    for level in LEVELS:
        state = path / "snapshots" / f"{snapshot_name(LOW_PHI)}.npz" if level == "low" else None
        source = PackingModel.from_run(path, state=state, comm=MPI.COMM_SELF)
        if not source.equilibrate().converged:
            raise HarnessError(f"source seed {seed} {level} is not an equilibrium")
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


def run_seeds(seeds, states: dict, save: Callable, source_run: Callable,
              seed_results: Callable, redo_failed: bool = False, workers: int = 1) -> dict:
    """``seed_results`` for every seed, ``workers`` seeds at a time (each ``source_run`` is
    its own compression process, each seed's variants one more process); ``save(states)``
    after each seed, so a stopped run resumes. A failing seed is reported at the end, after
    the others are saved."""
    failed = []
    if workers == 1:
        for seed in seeds:
            states.update(seed_results(seed, states, redo_failed))
            save(states)
        return states
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
    from multiprocessing import get_context

    with ThreadPoolExecutor(workers) as pool:  # the sources first: the bulk of the work
        list(pool.map(source_run, seeds))
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        jobs = {pool.submit(seed_results, seed, states, redo_failed): seed for seed in seeds}
        for job in as_completed(jobs):
            try:  # one failing seed must not lose the others' results
                states.update(job.result())
                save(states)
            except Exception as err:  # noqa: BLE001 - collected and raised below
                failed.append(f"seed {jobs[job]}: {type(err).__name__}: {err}")
    if failed:
        raise HarnessError("seeds failed (the others are saved): " + "; ".join(failed))
    return states


def by_seed(states: dict) -> dict:
    """The states by seed, then level (workers finish seeds in any order)."""
    def order(kv):
        seed, level = kv[0].split("_")
        return int(seed.removeprefix("seed")), LEVELS.index(level)

    return dict(sorted(states.items(), key=order))


def _summary_row(name, level, errors, skipped, total, dofs, cost) -> list:
    e = np.asarray(errors)
    stats = ["", "", ""]
    if e.size:
        se = f"{e.std(ddof=1) / np.sqrt(e.size):.2%}" if e.size > 1 else "—"
        stats = [f"{e.mean():+.2%} ± {se}", f"{np.abs(e).mean():.2%}", f"{np.abs(e).max():.2%}"]
    states = "all" if level is None else f"Π ≈ {'2' if level == 'low' else '6'}"
    return [name if level is None else "", states, f"{e.size + skipped} of {total}", skipped,
            f"{np.mean(dofs):.0f}", f"{np.mean(cost) if cost else np.nan:.1f}", *stats]


def error_summary(states: dict, names, reference: str) -> list[str]:
    """Each variant's μ error against ``reference`` over the states carried (all, then per Π
    level): the figure a resolution must be judged by, since one state's error moves with
    its soft modes. Only states where μ is a tangent modulus on both meshes count; the
    others are counted apart. A variant carried from another mesh than the source started
    closer to equilibrium, so its time is no like-for-like cost and is left out."""
    rows = []
    for name in names:
        for level in (None, *LEVELS):
            errors, cost, dofs, total, skipped = [], [], [], 0, 0
            for key, entry in states.items():
                r, ref = entry["variants"].get(name), entry["variants"].get(reference, {})
                if r is None or "mu_linear" not in ref or (
                        level is not None and not key.endswith(level)):
                    continue
                total += 1
                dofs.append(r["dofs"])
                if r.get("converged") and not (is_tangent(r) and is_tangent(ref)):
                    skipped += 1
                elif r.get("converged"):
                    errors.append(r["mu_linear"] / ref["mu_linear"] - 1.0)
                    if "carried_from" not in r:
                        cost.append(r["relax_s"] + r["mu_linear_s"])
            if total:
                rows.append(_summary_row(name, level, errors, skipped, total, dofs, cost))
    return table(["variant", "states", "converged", "not tangent", "dofs",
                  "cost (s): relax + μ, mean", "μ err, mean ± s.e.", "mean abs. μ err",
                  "largest abs. μ err"], rows)


def state_lines(key: str, entry: dict, reference: str, series: Sequence[str],
                h: Sequence[float]) -> list[str]:
    """The table of one state: every variant, with its μ error against ``reference`` and
    against the Richardson limit of ``series`` (spacings ``h``)."""
    v = entry["variants"]
    limit, order = richardson([num(v.get(n, {}).get("mu_linear")) for n in series], h)
    ref = num(v.get(reference, {}).get("mu_linear"))
    rows = []
    for name, r in v.items():
        if not r.get("converged"):
            reason = str(r.get("reason")).split(":")[0]
            rows.append([name, r["dofs"], r["iterations"], f"{r['relax_s']:.1f}",
                         f"not converged: {reason}", *[""] * 9])
            continue
        mu = r["mu_linear"]
        rows.append([name, r["dofs"], f"{r['iterations']} ({r['rescales']})",
                     f"{r['relax_s']:.1f}", f"{r['mu_linear_s']:.2f}",
                     "yes" if r["same_network"] else "NO", r["negative_eigenvalues"],
                     f"{r['pressure']:.4f}", f"{r['phi']:.4f}", f"{r['skin_fraction']:.4f}",
                     f"{mu:.4f}", f"{num(r['mu_step']):.4f}", f"{abs(mu / ref - 1):.2%}",
                     f"{abs(mu / limit - 1):.2%}"])
    return [f"### {key.replace('_', ', ')}: Π = {entry['pressure']:.2f} NkT "
            f"(μ limit {limit:.4f}, observed order {order:.2f})", "",
            *table(["variant", "dofs", "its (rescales)", "relax (s)", "μ (s)", "same network",
                    "neg. eig.", "Π", "φ", "skin", "μ linear", "μ step",
                    f"μ err vs {reference}", "μ err vs limit"], rows), ""]
