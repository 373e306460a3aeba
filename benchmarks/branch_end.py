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


def options(p) -> None:
    p.add_argument("--runs", type=Path, default=RUNS,
                   help="folder of run directories (default: the node-pair N = 36 ensemble)")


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


def _replay(path: Path, timers) -> dict:
    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.stepping import CompressionControl, StepController
    from hydrogel_dolfinx.protocols.tangent import compression_tangent, predicted_start

    info = json.loads((path / "run.json").read_text())
    control = CompressionControl.from_dict(info["parameters"]["control"])
    with np.load(path / "checkpoint.npz") as f:
        rows = json.loads(str(f["rows"]))
        delta = json.loads(str(f["controller"]))["delta"]
    model = PackingModel.from_run(path)
    try:
        step = StepController(control, delta).propose(rows)
        w = compression_tangent(model) if control.predictor == "tangent" else None
        s = math.exp(-step)
        model.deform_affine([s, s])
        predicted_start(model, step, w)
        norms: list[float] = []
        model.solver.monitor = lambda phase, it, fnorm: norms.append(float(fnorm))
        before = (dict(timers.own), dict(timers.calls))
        t0 = time.perf_counter()
        result = model.equilibrate()
        wall = time.perf_counter() - t0
        own = {k: v - before[0].get(k, 0.0) for k, v in timers.own.items()}
        calls = {k: v - before[1].get(k, 0) for k, v in timers.calls.items()}
        edge = _edge_probe(model)
    finally:
        model.close()
    last = rows[-1]
    return {
        "n_omega": float(info["parameters"]["config"]["n_omega"]),
        "seed": int(info["parameters"]["config"]["seed"]),
        "status": info.get("status"), "run_wall_s": info.get("wall_s"),
        "rejected_steps": info.get("rejected_steps"),
        "rejected_iterations": info.get("rejected_iterations"),
        "last_pressure": last["pressure"], "last_stretch_ratio": last["max_stretch_ratio"],
        "accepted": _accepted_cost(rows), "step": step,
        "reason": int(result.reason), "reason_name": _reason_name(int(result.reason)),
        "converged": bool(result.converged), "iterations": int(result.iterations),
        "gradient_norms": norms, "plateau_from": _plateau(norms) if norms else None,
        "wall_s": wall, "own_s": own, "calls": calls, "edge": edge,
        "load_average": os.getloadavg()[0], "machine": harness.machine()}


def run(args) -> None:
    timing = _timing()
    timers = timing.Timers()
    timing._install(timers)
    failed = []
    for path in sorted(Path(args.runs).glob("*/run.json")):
        status = json.loads(path.read_text()).get("status", "")
        if status.startswith("failed") and (path.parent / "checkpoint.npz").exists():
            failed.append(path.parent)
    if not failed:
        raise harness.HarnessError(f"{harness.relative(Path(args.runs))}: no failed run with "
                                   "a checkpoint to replay")
    for path in failed:
        print(f"replaying the last step of {path.name}", flush=True)
        record = _replay(path, timers)
        # read again before each write: nothing measured earlier is lost
        data = harness.read_data(NAME, required=False) or {"runs": {}}
        data["runs"][path.name] = record | {"runs_in": harness.relative(Path(args.runs))}
        data["runs"] = dict(sorted(data["runs"].items(),
                                   key=lambda kv: (kv[1]["seed"], -kv[1]["n_omega"])))
        harness.write_data(NAME, data)


def _per_iteration(r: dict, label: str) -> float:
    return r["calls"].get(label, 0) / max(r["iterations"], 1)


def report(args) -> list:
    data = harness.read_data(NAME)
    rows, cost = [], []
    for name, r in data["runs"].items():
        norms = r["gradient_norms"]
        edge = r["edge"]
        rows.append([name, f"{r['last_pressure']:.3f}", f"{r['last_stretch_ratio']:.1f}",
                     f"{r['step']:.3g}", f"{r['reason_name']} ({r['reason']})",
                     str(r["iterations"]), f"{norms[0]:.3g} → {norms[-1]:.3g}",
                     str(r["plateau_from"]),
                     ("none" if edge["admissible"] else edge["violation"]),
                     f"{edge['largest_nodal_share']:.2f}"])
        acc = r["accepted"]
        cost.append([name, f"{r['load_average']:.1f}",
                     f"{r['wall_s'] / max(r['iterations'], 1):.2f}",
                     f"{acc['per_iteration_s']:.2f}",
                     f"{_per_iteration(r, 'factorisation (MUMPS)'):.1f}",
                     f"{_per_iteration(r, 'line-search energies'):.1f}",
                     f"{r['own_s'].get('factorisation (MUMPS)', 0.0) / r['wall_s']:.0%}",
                     str(r["rejected_steps"]), str(r["rejected_iterations"]),
                     f"{r['run_wall_s'] - acc['wall_s'] - acc['mu_s']:.0f} of "
                     f"{r['run_wall_s']:.0f}"])
    machines = sorted({harness.machine_line(r["machine"]) for r in data["runs"].values()})
    lines = [
        f"Runs that ended failed, replayed from their checkpoints ({'; '.join(machines)}); "
        "the step is the one the controller proposed after the last accepted state. "
        f"‖∇E‖ stalls from the iteration where it stays within {PLATEAU:.0%} of its last "
        f"value; the edge test moves the last iterate by {PROBE:g} along −∇E.", "",
        *harness.table(["run", "Π, last state", "largest λ₁/λ₂, last state", "step δ",
                        "SNES reason", "iterations", "‖∇E‖ first → last", "stalled from",
                        "a move along −∇E violates", "largest node's share of ‖∇E‖"],
                       rows),
        "", "Cost of that solve per Newton iteration against the run's accepted states, and "
        "the run's whole end (rejected steps; wall time outside the accepted states' "
        "equilibria and μ). The replay may share the cores with other jobs (load average); "
        "the counts per iteration do not depend on it:", "",
        *harness.table(["run", "load average at the replay's end", "replay: s / iteration",
                        "accepted: s / iteration",
                        "replay: factorisations / iteration", "replay: energies / iteration",
                        "replay: factorisation share", "rejected steps", "their iterations",
                        "run's rest (s)"], cost)]
    out = harness.output_dir(NAME)
    return [harness.write_report(out / "branch_end.md", lines, args.force)]


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
