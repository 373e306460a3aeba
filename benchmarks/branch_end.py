"""Why a compression run ends where it does, and what its last stretch costs: the step after
its last accepted state, replayed from its checkpoint with the timers of ``profile.py``.

A run that ends ``failed: step below min_step`` spends its last stretch halving a step that
never converges (in ``ensemble_N36.md`` that stretch is the largest part of "the rest").
For every such run of a folder of runs (default: the node-pair ensemble of
``ensemble_statistics.py``), the step the controller proposed after the last accepted state
(the checkpoint's δ and pressure cap, the same predictor and solver) is solved again — its
first solve: the run's relaxation may add a saddle escape and a second solve — and
recorded: the SNES reason, ‖∇E‖ at every iteration and from which iteration it no longer
changes (by 1 %), the factorisations, line-search energies and wall time per Newton
iteration against those of the run's accepted states, and what a move of 1e-8 (dry length)
along −∇E from the last iterate would violate — a minimiser pressed onto the edge of the
admissible set has a finite gradient there, pointing out of it.

    python benchmarks/branch_end.py [--runs benchmarks/output/ensemble_statistics/runs]
    python benchmarks/branch_end.py --report-only

The data file accumulates (a replayed run replaces its record; records of runs not in the
folder are kept), so runs of several machines and folders can be collected.
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401

# isort: on
import importlib.util
import json
import math
import os
import time
from pathlib import Path

import ensemble_statistics as es
import harness
import numpy as np


def _timing():
    """benchmarks/profile.py, by path: ``import profile`` may find the standard library's."""
    spec = importlib.util.spec_from_file_location("profile_timers", harness.HERE / "profile.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


NAME = "branch_end"
RUNS = harness.OUTPUT / "ensemble_statistics" / "runs"
PLATEAU = 0.01  # ‖∇E‖ counted as stalled once it stays within this fraction of its last value
PROBE = 1e-8  # length of the move along −∇E that tests the edge of the admissible set
RULE = 5  # minimiser.PINNED_ITERATIONS where the stop on the edge is on


def options(p) -> None:
    p.add_argument("--runs", type=Path, default=RUNS,
                   help="folder of run directories (default: the node-pair N = 36 ensemble)")
    p.add_argument("--rerun", action="store_true",
                   help="also run each failed run again, whole, with the stop on the edge on")
    p.add_argument("--completed", action="store_true",
                   help="also run the completed runs again, whole, with the stop on")
    p.add_argument("--only", default="", help="run names to take, comma-separated")


def _reason_name(reason: int) -> str:
    from petsc4py import PETSc

    names = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if k.isupper()}
    return names.get(reason, str(reason))


def _plateau(norms: list[float]) -> int:
    """First iteration from which ‖∇E‖ stays within PLATEAU of its last value."""
    last = norms[-1]
    k = len(norms) - 1
    while k > 0 and abs(norms[k - 1] - last) <= PLATEAU * last:
        k -= 1
    return k


def _accepted_cost(rows: list[dict]) -> dict:
    """Wall time per Newton iteration of the accepted states (their equilibria only)."""
    its = sum(r["snes_iterations"] for r in rows)
    wall = sum(r["wall_s"] for r in rows)
    return {"states": len(rows), "iterations": its, "wall_s": wall,
            "per_iteration_s": wall / max(its, 1),
            "mu_s": sum(r.get("shear_wall_s", 0.0) or 0.0 for r in rows)}


def _edge_probe(model) -> dict:
    """What a move of PROBE along −∇E from the current state violates (the state is
    restored), and how much of ‖∇E‖ one node carries."""
    from hydrogel_dolfinx.solver.items import violations

    eq = model.solver
    g = eq.assemble_residual().array.copy()
    u0 = model.u.x.array.copy()
    trial = u0.copy()
    trial[: g.size] -= PROBE * g / max(np.abs(g).max(), 1e-300)
    model.set_state(trial, model.box)
    ok, why = eq.admissible(), violations(eq.items)
    model.set_state(u0, model.box)
    nodal = np.linalg.norm(g.reshape(-1, 2), axis=1)
    return {"admissible": bool(ok), "violation": why,
            "largest_nodal_share": float(nodal.max() / max(np.linalg.norm(g), 1e-300))}


def _start(model, path: Path, step: float, tangent: bool) -> None:
    """The start of the step ``step`` after the checkpoint of ``path``, made as the run made
    it: contact lists built afresh at the accepted state (before and after its tangent, as
    around μ), the affine map, the predictor. Each solve starts from here, so that the lists
    of an earlier solve do not carry into the round-off of the next."""
    from hydrogel_dolfinx.protocols.tangent import compression_tangent, predicted_start

    model.load_state(path / "checkpoint.npz")
    model.contact.rebuild_candidates()
    w = compression_tangent(model) if tangent else None
    model.contact.rebuild_candidates()
    s = math.exp(-step)
    model.deform_affine([s, s])
    predicted_start(model, step, w)


def _solve(model, timers) -> dict:
    """One solve from the current state, timed; the record of ``_replay``."""
    norms: list[float] = []
    model.solver.monitor = lambda phase, it, fnorm: norms.append(float(fnorm))
    before = (dict(timers.own), dict(timers.calls))
    t0 = time.perf_counter()
    result = model.equilibrate()
    wall = time.perf_counter() - t0
    return {"reason": int(result.reason), "reason_name": _reason_name(int(result.reason)),
            "converged": bool(result.converged), "pinned": bool(result.pinned),
            "iterations": int(result.iterations), "gradient_norms": norms,
            "plateau_from": _plateau(norms) if norms else None, "wall_s": wall,
            "own_s": {k: v - before[0].get(k, 0.0) for k, v in timers.own.items()},
            "calls": {k: v - before[1].get(k, 0) for k, v in timers.calls.items()},
            "edge": _edge_probe(model), "load_average": os.getloadavg()[0]}


def _replay(path: Path, timers) -> dict:
    """The step after the last accepted state of the run in ``path``, solved without and
    with the stop on the edge of the admissible set (``PINNED_ITERATIONS``)."""
    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.stepping import CompressionControl, StepController
    from hydrogel_dolfinx.solver import minimiser

    info = json.loads((path / "run.json").read_text())
    control = CompressionControl.from_dict(info["parameters"]["control"])
    with np.load(path / "checkpoint.npz") as f:
        rows = json.loads(str(f["rows"]))
        delta = json.loads(str(f["controller"]))["delta"]
    model = PackingModel.from_run(path)
    default = minimiser.PINNED_ITERATIONS
    try:
        step = StepController(control, delta).propose(rows)
        tangent = control.predictor == "tangent"
        minimiser.PINNED_ITERATIONS = None
        _start(model, path, step, tangent)
        without = _solve(model, timers)
        minimiser.PINNED_ITERATIONS = RULE
        _start(model, path, step, tangent)
        with_rule = _solve(model, timers)
    finally:
        minimiser.PINNED_ITERATIONS = default
        model.close()
    last = rows[-1]
    return {
        "n_omega": float(info["parameters"]["config"]["n_omega"]),
        "seed": int(info["parameters"]["config"]["seed"]),
        "status": info.get("status"), "run_wall_s": info.get("wall_s"),
        "rejected_steps": info.get("rejected_steps"),
        "rejected_iterations": info.get("rejected_iterations"),
        "last_pressure": last["pressure"], "last_stretch_ratio": last["max_stretch_ratio"],
        "accepted": _accepted_cost(rows), "step": step, "pinned_iterations": RULE,
        "without_rule": without, "with_rule": with_rule, "machine": harness.machine()}


def _rerun(path: Path, key: str) -> dict:
    """The whole run of ``path`` again with the stop on the edge on (into OUT/runs, resumed
    if there), compared row by row with the original."""
    from hydrogel_dolfinx.analysis.statistics import load_run
    from hydrogel_dolfinx.config import PackingConfig
    from hydrogel_dolfinx.protocols.compression import CompressionStopped, compress
    from hydrogel_dolfinx.protocols.stepping import CompressionControl
    from hydrogel_dolfinx.solver import minimiser

    info = json.loads((path / "run.json").read_text())
    out = harness.output_dir(NAME) / "runs" / key
    config = PackingConfig.from_dict(info["parameters"]["config"])
    control = CompressionControl.from_dict(info["parameters"]["control"])
    out.parent.mkdir(parents=True, exist_ok=True)
    default, minimiser.PINNED_ITERATIONS = minimiser.PINNED_ITERATIONS, RULE
    with open(out.parent / f"{path.name}.log", "a") as log:
        try:
            compress(config, control, out, resume=(out / "checkpoint.npz").exists(),
                     progress=False, log=lambda line: print(line, file=log, flush=True))
        except CompressionStopped:
            pass  # the status says how it ended
        finally:
            minimiser.PINNED_ITERATIONS = default
    a, b = load_run(path), load_run(out)
    n = min(a["columns"]["pressure"].size, b["columns"]["pressure"].size)
    dp = np.abs(b["columns"]["pressure"][:n] / a["columns"]["pressure"][:n] - 1.0)
    dmu = np.abs(b["columns"]["mu_step"][:n] - a["columns"]["mu_step"][:n])

    def summary(r):
        return {"status": r["status"], "rows": int(r["columns"]["pressure"].size),
                "last_pressure": float(r["columns"]["pressure"][-1]),
                "rejected_steps": r["info"].get("rejected_steps"),
                "rejected_iterations": r["info"].get("rejected_iterations"),
                "wall_s": r["info"].get("wall_s"),
                "iterations": int(np.nansum(r["columns"]["snes_iterations"]))}

    return {"original": summary(a), "rerun": summary(b), "common_rows": n,
            "max_rel_pressure_change": float(np.nanmax(dp)) if n else None,
            "max_mu_change": float(np.nanmax(dmu)) if n else None,
            "machine": harness.machine()}


def _key(folder: Path, path: Path) -> str:
    """A run's record name: its ensemble folder and its own (ensembles share run names)."""
    return f"{Path(folder).resolve().parent.name}/{path.name}"


def run(args) -> None:
    timing = _timing()
    timers = timing.Timers()
    timing._install(timers)
    chosen = []
    for path in sorted(Path(args.runs).glob("*/run.json")):
        status = json.loads(path.read_text()).get("status", "")
        if args.only and path.parent.name not in args.only.split(","):
            continue
        if status.startswith("failed") and (path.parent / "checkpoint.npz").exists():
            chosen.append((path.parent, True))
        elif status == "completed" and args.completed:
            chosen.append((path.parent, False))
    if not chosen:
        raise harness.HarnessError(f"{harness.relative(Path(args.runs))}: no failed run with "
                                   "a checkpoint to replay (nor completed ones, with "
                                   "--completed)")
    for path, failed in chosen:
        key = _key(args.runs, path)
        info = json.loads((path / "run.json").read_text())
        record = {"n_omega": float(info["parameters"]["config"]["n_omega"]),
                  "seed": int(info["parameters"]["config"]["seed"]),
                  "contact": info["parameters"]["config"]["contact"],
                  "status": info.get("status")}
        if failed:
            print(f"{key}: replaying its last step", flush=True)
            record |= _replay(path, timers)
        if args.rerun or not failed:
            print(f"{key}: the whole run again", flush=True)
            record["rerun"] = _rerun(path, key)
        record["runs_in"] = harness.relative(Path(args.runs))
        # read again before each write, under a lock: nothing measured earlier, or by an
        # invocation beside this one, is lost
        with es._locked(harness.data_path(NAME, ".lock")):
            data = harness.read_data(NAME, required=False) or {"runs": {}}
            data["runs"][key] = data["runs"].get(key, {}) | record
            data["runs"] = dict(sorted(data["runs"].items(), key=lambda kv: (
                kv[0].split("/")[0], kv[1]["seed"], -kv[1]["n_omega"])))
            harness.write_data(NAME, data)


def _per_iteration(solve: dict, label: str) -> float:
    return solve["calls"].get(label, 0) / max(solve["iterations"], 1)


def _solve_row(name: str, r: dict, which: str) -> list[str]:
    v = r[which]
    norms, edge = v["gradient_norms"], v["edge"]
    return [name, "off" if which == "without_rule" else f"on ({r['pinned_iterations']})",
            f"{v['reason_name']} ({v['reason']})", str(v["iterations"]),
            f"{norms[0]:.3g} → {norms[-1]:.3g}", str(v["plateau_from"]),
            "none" if edge["admissible"] else edge["violation"],
            f"{edge['largest_nodal_share']:.2f}", f"{v['wall_s']:.1f}",
            f"{v['wall_s'] / max(v['iterations'], 1):.2f}",
            f"{_per_iteration(v, 'factorisation (MUMPS)'):.1f}",
            f"{_per_iteration(v, 'line-search energies'):.1f}",
            f"{v['own_s'].get('factorisation (MUMPS)', 0.0) / max(v['wall_s'], 1e-9):.0%}",
            f"{v['load_average']:.1f}"]


def report(args) -> list:
    data = harness.read_data(NAME)
    runs, solves, reruns = [], [], []
    for name, r in data["runs"].items():
        if "rerun" in r:
            x = r["rerun"]
            for label in ("original", "rerun"):
                o = x[label]
                reruns.append([name, r.get("contact", "node-pair"), label, o["status"],
                               str(o["rows"]), f"{o['last_pressure']:.4f}",
                               str(o["rejected_steps"]), str(o["rejected_iterations"]),
                               str(o["iterations"]), f"{o['wall_s']:.0f}"])
            reruns.append([name, "", "rerun against original", "", f"{x['common_rows']} common",
                           f"largest relative ΔΠ {x['max_rel_pressure_change']:.1e}", "", "",
                           "", f"largest Δμ {x['max_mu_change']:.1e}"])
        if "without_rule" not in r:  # a completed run: rerun only
            continue
        acc = r["accepted"]
        runs.append([name, r["status"], f"{r['last_pressure']:.3f}",
                     f"{r['last_stretch_ratio']:.1f}", f"{r['step']:.3g}",
                     str(r["rejected_steps"]), str(r["rejected_iterations"]),
                     f"{acc['per_iteration_s']:.2f}",
                     f"{r['run_wall_s'] - acc['wall_s'] - acc['mu_s']:.0f} of "
                     f"{r['run_wall_s']:.0f}"])
        solves += [_solve_row(name, r, "without_rule"), _solve_row(name, r, "with_rule")]
    machines = sorted({harness.machine_line(r.get("machine") or r["rerun"]["machine"])
                       for r in data["runs"].values()})
    lines = [
        f"Runs that ended failed, replayed from their checkpoints ({'; '.join(machines)}); "
        "the step is the one the controller proposed after the last accepted state.", "",
        *harness.table(["run", "status", "Π, last state", "largest λ₁/λ₂, last state",
                        "step δ", "rejected steps", "their iterations",
                        "accepted states: s / iteration",
                        "rest (s): outside the accepted equilibria and μ"], runs),
        "", "That step's first solve, without and with the stop on the edge of the admissible "
        f"set (minimiser.PINNED_ITERATIONS). ‖∇E‖ stalls from the iteration where it stays "
        f"within {PLATEAU:.0%} of its last value; the edge test moves the last iterate by "
        f"{PROBE:g} along −∇E. Time per iteration depends on the load (other jobs on the "
        "cores: load average); the counts per iteration do not:", "",
        *harness.table(["run", "stop on the edge", "SNES reason", "iterations",
                        "‖∇E‖ first → last", "stalled from", "a move along −∇E violates",
                        "largest node's share of ‖∇E‖", "wall (s)", "s / iteration",
                        "factorisations / iteration", "energies / iteration",
                        "factorisation share", "load average"], solves)]
    if reruns:
        lines += ["", f"Whole runs again with the stop on the edge on ({RULE} iterations), "
                  "against the original (failed runs, and completed ones with "
                  "`--completed`):", "",
                  *harness.table(["run", "contact", "", "status", "rows", "Π at the end",
                                  "rejected steps", "their iterations",
                                  "accepted states' iterations", "wall (s)"], reruns)]
    out = harness.output_dir(NAME)
    return [harness.write_report(out / "branch_end.md", lines, args.force)]


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
