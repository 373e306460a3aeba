"""Three changes to the Newton step at low pressure, each replayed on the same compression steps.

Below Π ≈ 3 NkT a smooth-barrier step takes 15–40 Newton iterations (``newton_trace``). A
trace of one (16 particles, Π ≈ 1.3) shows two stretches: the items cut the Newton step (a
particle would cross into a contact the quadratic model does not see yet), and the energy
line search then keeps 0.1 of the cut step, its cubic model's lower bound, for about a dozen
iterations; elsewhere the Hessian is indefinite and the inertia correction shortens the step.
Each variant here answers one of the two:

* **convex correction**: where the exact Hessian is indefinite, factorise again with every
  contact pair's block projected to positive semi-definite (``hessian(project=True)``), and
  shift only if that is still indefinite: the contacts corrected where they are, not by a
  shift of every mode (the exact Hessian is kept wherever it is definite);
* **expanded corrected steps**: after an inertia-corrected Newton step, double it (up to
  ``EXPAND`` times, within the items' step limits) while the energy keeps falling;
* **line minimum of cut steps**: where an item cut the step, the line search starts from
  the energy's minimum along the cut step (golden section, +∞ outside the model) instead of
  its cut end: the package's ``--cut-search minimum``
  (:func:`hydrogel_dolfinx.solver.linesearch.golden_minimum`).

From snapshots of finished ``contact_models`` runs (16 particles), ``STEPS`` consecutive
compression steps of the run's own δ after that snapshot (affine map, tangent predictor, its
saddle escapes; a failed step is halved from the last state, as the protocol does, up to
``HALVINGS`` times) under each variant. Reported: Newton iterations per step, failed solves
included, and in all, the rejections, the time, and whether each step ends in the package's
state.

    python benchmarks/step_variants.py [--report-only]   # needs the contact_models runs below
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import harness

NAME = "step_variants"
# (source run under contact_models/runs, snapshot)
SOURCES = (("smooth_0.01_definite_nomega1_133_seed6", "phi_1.500"),
           ("smooth_0.01_definite_nomega1_133_seed6", "phi_1.900"),
           ("smooth_0.003_definite_nomega1_20_seed1", "phi_1.500"),
           ("smooth_0.003_definite_nomega1_20_seed1", "phi_1.900"),
           ("smooth_0.01_h0.05_nomega1_20_seed1", "phi_1.500"))
STEPS = 4
HALVINGS = 3  # a step that fails is halved, as the protocol does, up to this many times
EXPAND = 4  # doublings at most
VARIANTS = ("package", "convex correction", "expanded corrected steps",
            "line minimum of cut steps")
SAME_STATE = 1e-6  # |Π/Π_package − 1| below which a step ended in the package's state


def _convex(eq, kernel, counts):
    """Re-make an indefinite Newton system with the pairs' projected blocks (module doc)."""
    exact, jacobian = kernel.hessian, eq._jacobian
    project = [False]
    kernel.hessian = lambda: exact(project=project[0])

    def wrapped(snes, x, A, P):
        seen = eq.negative_curvature_seen
        jacobian(snes, x, A, P)
        if eq._phase != 2 and eq.negative_curvature_seen > seen:
            counts["changed"] += 1
            project[0] = True
            try:
                jacobian(snes, x, A, P)
            finally:
                project[0] = False

    eq._jacobian = wrapped


def _expanded(eq, counts):
    jacobian, precheck = eq._jacobian, eq._precheck
    corrected = [False]

    def wrapped(snes, x, A, P):
        seen = eq.negative_curvature_seen
        jacobian(snes, x, A, P)
        corrected[0] = eq.negative_curvature_seen > seen

    def longer(x, y):
        from mpi4py import MPI

        precheck(x, y)
        if eq._phase != 1 or not corrected[0]:
            return
        at, done = eq.ray_energy(x, y)
        best, scale = at(1.0), 1.0
        for _ in range(EXPAND):
            eq._set_state(x)  # the items' step limits are taken from x
            y.copy(eq._step.x.petsc_vec)
            eq._step.x.petsc_vec.scale(-2.0 * scale)
            eq._step.x.scatter_forward()
            allowed = eq.comm.allreduce(min(item.max_step(eq.u, eq._step) for item in eq.items),
                                        MPI.MIN)
            if allowed < 1.0 or not (e := at(2.0 * scale)) < best:
                break
            best, scale = e, 2.0 * scale
        done()
        if scale > 1.0:
            counts["changed"] += 1
            y.scale(scale)

    eq._jacobian = wrapped
    eq._precheck = longer


def replay(run, snapshot: str, delta: float, variant: str) -> dict:
    """``STEPS`` compression steps of ``run`` from ``snapshot`` under ``variant``."""
    from newton_trace import model_retries

    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.relaxation import relax
    from hydrogel_dolfinx.protocols.tangent import compression_tangent, predicted_start

    model = PackingModel.from_run(run, state=run / "snapshots" / f"{snapshot}.npz")
    eq = model.solver
    counts = {"changed": 0}
    # the SNES objects bind the callbacks when first made: wrap them before the first solve
    if variant == "convex correction":
        _convex(eq, model.contact.kernel, counts)
    elif variant == "expanded corrected steps":
        _expanded(eq, counts)
    elif variant == "line minimum of cut steps":
        eq.cut_search = "minimum"  # the package's option (--cut-search minimum)
    steps = []
    try:
        if not model.equilibrate().converged:
            raise harness.HarnessError(f"{run}/{snapshot}: the snapshot does not re-equilibrate")
        retries = model_retries(run)
        for _ in range(STEPS):
            w = compression_tangent(model)
            u0, box0 = model.get_state()
            step, spent, rejected, t0 = delta, 0, 0, time.perf_counter()
            while True:  # the protocol's rejection: back to the state, half the step
                s = math.exp(-step)
                model.deform_affine([s, s])
                predicted_start(model, step, w)
                result, negative, iterations = relax(model, retries)
                spent += iterations
                ok = bool(result.converged and negative == 0)
                if ok or rejected == HALVINGS:
                    break
                model.set_state(u0, box0)
                step, rejected = 0.5 * step, rejected + 1
            steps.append({"converged": ok, "iterations": spent, "rejected": rejected,
                          "delta": step, "wall_s": time.perf_counter() - t0,
                          "pressure": model.observables()["pressure"] if ok else None})
            print(f"  {variant}: {spent} its, {rejected} rejected, "
                  f"{'ok' if ok else 'FAILED'}", flush=True)
            if not ok:
                break
    finally:
        model.close()
    return {"steps": steps, "changed": counts["changed"] + eq.cut_minima}


def run(args) -> None:
    from mpi4py import MPI
    from newton_trace import _row_after

    if MPI.COMM_WORLD.size > 1:
        raise harness.HarnessError("step_variants.py runs on one process")
    data = harness.read_data(NAME, required=False) or {"benchmark": NAME, "cases": {}}
    for source, snapshot in SOURCES:
        path = harness.OUTPUT / "contact_models" / "runs" / source
        if not (path / "snapshots" / f"{snapshot}.npz").exists():
            raise harness.HarnessError(f"{harness.relative(path)}: no {snapshot} snapshot; run "
                                       "that variant of contact_models.py first")
        delta = _row_after(path, snapshot)["delta"]
        for variant in VARIANTS:
            key = f"{source}/{snapshot}/{variant}"
            if key in data["cases"]:
                continue
            print(key, flush=True)
            data["cases"][key] = {"source": source, "snapshot": snapshot, "delta": delta,
                                  "variant": variant} | replay(path, snapshot, delta, variant)
            data["machine"] = harness.machine()
            harness.write_data(NAME, data)


def report(args) -> list[Path]:
    data = harness.read_data(NAME)
    cases = data["cases"]
    rows = []
    for (source, snapshot) in SOURCES:
        package = cases.get(f"{source}/{snapshot}/package")
        if package is None:
            continue
        for variant in VARIANTS:
            c = cases.get(f"{source}/{snapshot}/{variant}")
            if c is None:
                continue
            steps = c["steps"]
            done = [s for s in steps if s["converged"]]
            same = sum(1 for s, p in zip(steps, package["steps"], strict=False)
                       if s["converged"] and p["converged"]
                       and abs(s["pressure"] / p["pressure"] - 1) < SAME_STATE)
            its = sum(s["iterations"] for s in steps)
            ref = sum(p["iterations"] for p in package["steps"][:len(steps)])
            rows.append([f"{source}, {snapshot}", f"{c['delta']:g}", variant,
                         f"{len(done)} of {STEPS}", sum(s.get("rejected", 0) for s in steps),
                         ", ".join(str(s["iterations"]) for s in steps),
                         f"{its} ({its / ref:.2f})" if ref else its, c["changed"],
                         f"{same} of {len(steps)}",
                         f"{sum(s['wall_s'] for s in steps):.1f}"])
    lines = [f"From snapshots of the contact-model runs (smooth barrier, 16 particles; h = "
             f"0.07 unless named); {STEPS} consecutive steps of the run's own δ under each "
             f"variant, a failed one halved up to {HALVINGS} times; machine "
             f"{harness.machines_line(data)}. Newton its: per step, its failed solves "
             "included (a step failing at every halving ends the replay); in all: their sum, "
             "and in brackets over the package's on the same steps. Changed: Newton "
             "iterations whose step the variant changed. Same "
             f"state: steps ending within {SAME_STATE:g} of the package's Π. Wall: the "
             "steps' own time on the machine as loaded as it was (the convex correction "
             "also pays for the package's shift search before it refactorises).", "",
             *harness.table(["source", "δ", "variant", "converged", "rejected",
                             "Newton its per step",
                             "in all (÷ package)", "changed", "same state", "wall (s)"],
                            rows), ""]
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force)]


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report))
