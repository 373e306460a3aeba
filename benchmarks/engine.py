"""The engine before and after the speed work, on the same runs and the same machine.

Three comparisons, each a pair of compressions run at the same time (one per core, so both see
the same load):

* **engine**: commit ``baafa6b`` (every Newton iteration re-analysed its matrix, a separate
  factorisation for each inertia check and for μ, the affine start) against the package as it
  is, on one 16-particle run (NΩ = 1/133, seed 1, default mesh, to Π = 4 NkT, μ at every
  state). The earlier engine runs from a git worktree of that commit.
* **predictor**: the affine start against the tangent predictor, both with today's engine
  (``--predictor affine`` / ``tangent``), on the same run.
* **correction**: the inertia correction searched afresh at every Newton iteration (``--correction
  fresh``) against the last one carried, shrunk, into the next (``carried``), on the same run
  with node pairs and with the smooth barrier (d̂ = 0.03).
* **cut search**: the energy line search of a step an item cut from the cut end
  (``--cut-search backtrack``) against from the energy's minimum along it (``minimum``),
  with node pairs and with the smooth barrier (d̂ = 0.03).
* **budget**: 40 Newton iterations per solve phase against 100 (``--newton-iterations``), with
  node pairs, with the smooth barrier, and with node pairs and the carried correction. A solve
  that runs out of iterations rejects its step and the step is halved, so near jamming the
  budget decides how many iterations are spent on steps that no row records.
* **μ certificate**: whether starting μ's strain step from the linear response (today) picks
  the same tangent states as starting it from the affine map (before): both routes, both
  starts, at every state of the predictor run.

Reported per run: accepted states, rejected steps, Newton iterations (of the accepted states,
per accepted state, per state above Π = 0.5, and those the rejected steps spent, read from the
run's log), wall time, and the final Π and φ.

    python benchmarks/engine.py [--only engine,predictor,correction,...] [--report-only]
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import harness
import numpy as np

NAME = "engine"
OUT = harness.OUTPUT / NAME
BASELINE = "baafa6b"
COMMAND = ["compress", "--n", "4", "--seed", "1", "--n-omega", "1/133", "--target-pressure",
           "4", "--no-progress"]  # not --quiet: the log counts the rejected steps
SMOOTH = ["--contact", "smooth-barrier", "--barrier-width", "0.03", "--polish", "plain"]
CARRIED = ["--correction", "carried"]
PAIRS = {  # comparison: ((run name, code: "baseline" | "package", extra options), (...))
    "engine": (("baseline", "baseline", []), ("package", "package", [])),
    "predictor": (("affine", "package", ["--predictor", "affine"]),
                  ("tangent", "package", ["--predictor", "tangent"])),
    "correction": (("fresh", "package", ["--correction", "fresh"]),
                   ("carried", "package", ["--correction", "carried"])),
    "correction (smooth barrier)": (
        ("smooth_fresh", "package", [*SMOOTH, "--correction", "fresh"]),
        ("smooth_carried", "package", [*SMOOTH, "--correction", "carried"])),
    "cut search": (("backtrack", "package", ["--cut-search", "backtrack"]),
                   ("minimum", "package", ["--cut-search", "minimum"])),
    "cut search (smooth barrier)": (
        ("smooth_backtrack", "package", [*SMOOTH, "--cut-search", "backtrack"]),
        ("smooth_minimum", "package", [*SMOOTH, "--cut-search", "minimum"])),
    "budget": (("budget_40", "package", ["--newton-iterations", "40"]),
               ("budget_100", "package", ["--newton-iterations", "100"])),
    "budget (smooth barrier)": (
        ("smooth_budget_40", "package", [*SMOOTH, "--newton-iterations", "40"]),
        ("smooth_budget_100", "package", [*SMOOTH, "--newton-iterations", "100"])),
    "budget (carried correction)": (
        ("carried_budget_40", "package", [*CARRIED, "--newton-iterations", "40"]),
        ("carried_budget_100", "package", [*CARRIED, "--newton-iterations", "100"])),
}
# the rejection line of the log; older logs do not give the iterations
REJECTED = re.compile(r"step rejected \(reason [^,)]*, (\d+) Newton iterations\)")
COLUMNS = ("pressure", "phi", "snes_iterations", "wall_s", "shear_wall_s", "mu_linear",
           "mu_step", "rearrangement")


def _baseline_tree() -> Path:
    tree = OUT / "baseline_tree"
    if not (tree / "hydrogel_dolfinx").exists():
        subprocess.run(["git", "-C", str(harness.ROOT), "worktree", "add", "--detach",
                        str(tree), BASELINE], check=True)
    return tree


def _compress(name: str, code: str, extra: list[str]) -> Path:
    out = OUT / "runs" / name
    if (out / "run.json").exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    tree = _baseline_tree() if code == "baseline" else harness.ROOT
    env = {"PYTHONPATH": str(tree)}
    with open(out.parent / f"{name}.log", "w") as log:
        subprocess.run([sys.executable, "-m", "hydrogel_dolfinx.cli", *COMMAND, *extra,
                        "--out", str(out)], cwd=tree, env={**os.environ, **env}, stdout=log,
                       stderr=subprocess.STDOUT, check=True)
    return out


def _collect(path: Path) -> dict:
    from hydrogel_dolfinx.analysis.statistics import load_run

    r = load_run(path)
    log = (path.parent / f"{path.name}.log").read_text() if (
        path.parent / f"{path.name}.log").exists() else ""
    return {"status": r["status"], "wall_s": r["info"].get("wall_s"),
            "rejected": log.count("step rejected"),
            "rejected_iterations": (sum(int(k) for k in REJECTED.findall(log))
                                    if REJECTED.search(log) or "step rejected" not in log
                                    else None),
            "columns": {k: r["columns"][k].tolist() for k in COLUMNS if k in r["columns"]}}


def _certificate(path: Path) -> list[dict]:
    """μ by both routes, the strain step from both starts, at every saved snapshot and the
    final state of a run."""
    from mpi4py import MPI

    from hydrogel_dolfinx.analysis.shear import (
        PackingStrain,
        shear_modulus_linear,
        shear_modulus_step,
    )
    from hydrogel_dolfinx.model import PackingModel

    states = sorted((path / "snapshots").glob("*.npz")) + [None]
    out = []
    for state in states:
        model = PackingModel.from_run(path, state=state, comm=MPI.COMM_SELF)
        target = PackingStrain(model)
        linear = shear_modulus_linear(target)
        entry = {"state": "final" if state is None else state.stem, "mu_linear": linear.mu,
                 "pressure": model.observables()["pressure"]}
        for key, response in (("affine", None), ("linear", linear.response)):
            try:
                r = shear_modulus_step(target, 1e-4, response)
                entry[f"mu_step_{key}"], entry[f"its_{key}"] = r.mu, r.iterations
            except RuntimeError:
                entry[f"mu_step_{key}"], entry[f"its_{key}"] = float("nan"), -1
        out.append(entry)
        model.close()
    return out


def run(args) -> None:
    data = harness.read_data(NAME, required=False) or {"runs": {}}
    only = [c.strip() for c in args.only.split(",") if c.strip()]
    unknown = sorted(set(only) - set(PAIRS) - {"certificate"})
    if unknown:
        raise harness.HarnessError(f"--only: unknown comparisons {unknown}; "
                                   f"choose from {[*PAIRS, 'certificate']}")
    for comparison, pair in PAIRS.items():
        if only and comparison not in only:
            continue
        with ThreadPoolExecutor(2) as pool:  # the two at once: the same load on both
            paths = list(pool.map(lambda spec: _compress(*spec), pair))
        for (name, _, extra), path in zip(pair, paths, strict=True):
            data["runs"][name] = {"comparison": comparison, "options": extra, **_collect(path)}
    if not only or "certificate" in only:
        data["certificate"] = _certificate(OUT / "runs" / "tangent")
    harness.write_data(NAME, data)


def _row(name: str, r: dict) -> list:
    c = {k: np.array([harness.num(v) for v in c_]) for k, c_ in r["columns"].items()}
    its = c["snes_iterations"]
    loaded = c["pressure"] >= 0.5
    spent = r.get("rejected_iterations")
    return [name, r["status"], len(its), r["rejected"], int(its.sum()),
            "—" if spent is None else spent,
            f"{its[1:].mean():.1f}", f"{its[loaded].mean():.1f}" if loaded.any() else "—",
            f"{harness.num(r['wall_s']):.0f}", f"{c['pressure'][-1]:.3f}",
            f"{c['phi'][-1]:.4f}"]


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    lines = [f"N = 16, NΩ = 1/133, seed 1, default mesh, to Π = 4 NkT with μ at every state; "
             f"each pair run at the same time, one per core; machine "
             f"{harness.machines_line(data)}.", ""]
    header = ["run", "status", "states", "rejected steps", "Newton its",
              "its in rejected steps", "its / step",
              "its / step at Π ≥ 0.5", "wall (s)", "final Π", "final φ"]
    for comparison in PAIRS:
        rows = [_row(n, r) for n, r in data["runs"].items() if r["comparison"] == comparison]
        if rows:
            lines += [f"### {comparison}", ""] + harness.table(header, rows) + [""]
    cert = data.get("certificate", [])
    if cert:
        rows = []
        for e in cert:
            mu = harness.num(e["mu_linear"])
            same = [bool(harness.tangent([mu], [harness.num(e[f"mu_step_{k}"])])[0])
                    for k in ("affine", "linear")]
            rows.append([e["state"], f"{harness.num(e['pressure']):.3f}", f"{mu:.5f}",
                         f"{harness.num(e['mu_step_affine']):.5f} ({e['its_affine']})",
                         f"{harness.num(e['mu_step_linear']):.5f} ({e['its_linear']})",
                         "yes" if same[0] == same[1] else "NO"])
        lines += ["### μ certificate: the strain step from the affine map and from the linear "
                  "response", ""]
        lines += harness.table(["state", "Π", "μ linear", "μ step, affine start (its)",
                                "μ step, linear start (its)", "same tangent verdict"],
                               rows) + [""]
    return [harness.write_report(harness.output_dir(NAME) / "engine.md", lines,
                                 force=args.force)]


def options(p) -> None:
    p.add_argument("--only", default="", help="comma list of comparisons (default: all); "
                   "the others keep their stored results")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
