"""Four changes to the Newton step at low pressure, each replayed on the same compression steps.

Below Π ≈ 3 NkT a smooth-barrier step takes 15–40 Newton iterations (``newton_trace``). A
trace of one (16 particles, Π ≈ 1.3) shows two stretches: the items cut the Newton step (a
particle would cross into a contact the quadratic model does not see yet), and the energy
line search then keeps 0.1 of the cut step, its cubic model's lower bound, for about a dozen
iterations; elsewhere the Hessian is indefinite and the inertia correction shortens the step.
The first three variants here answer one of the two each; the fourth leaves the steps alone
and makes each iteration cheaper:

* **convex correction**: where the exact Hessian is indefinite, factorise again with every
  contact pair's block projected to positive semi-definite (``hessian(project=True)``), and
  shift only if that is still indefinite: the contacts corrected where they are, not by a
  shift of every mode (the exact Hessian is kept wherever it is definite);
* **expanded corrected steps**: after an inertia-corrected Newton step, double it (up to
  ``EXPAND`` times, within the items' step limits) while the energy keeps falling;
* **line minimum of cut steps**: where an item cut the step, the line search starts from
  the energy's minimum along the cut step (golden section, +∞ outside the model) instead of
  its cut end: the package's ``--cut-search minimum``
  (:func:`hydrogel_dolfinx.solver.linesearch.golden_minimum`);
* **lagged factor**: the Newton system ``(H + λM) p = −∇E`` solved by CG preconditioned
  with the last definite LDLᵀ of an earlier iteration (the matrix changed since, the factor
  is kept), to ``LAG_RTOL`` within ``LAG_ITERATIONS``; where CG meets negative curvature it
  tries again with the last inertia correction /√10 added (the package's first trial,
  :func:`~hydrogel_dolfinx.solver.linalg.definite_shift`), and where that fails too, or in
  the plain polish, the package's own iteration factorises afresh. A CG iteration costs one
  triangular solve and one product, a fraction of a numeric factorisation; whether the
  trade pays is the question. Its settings were chosen on the first source below (rtol
  1e-2 and 1e-3, 4 to 40 iterations, without and with the corrected retry) and kept for
  the others.

From snapshots of finished ``contact_models`` runs (16 particles), ``STEPS`` consecutive
compression steps of the run's own δ after that snapshot (affine map, tangent predictor, its
saddle escapes; a failed step is halved from the last state, as the protocol does, up to
``HALVINGS`` times) under each variant. Reported: Newton iterations per step, failed solves
included, and in all, the rejections, the numeric factorisations and CG iterations, the time,
and whether each step ends in the package's state.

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
# the lagged factor: CG on the new Newton system, preconditioned by the last definite LDLᵀ,
# accepted when it reaches LAG_RTOL within LAG_ITERATIONS (each one triangular solve, about
# 1/8 of a numeric factorisation at these sizes: profile.md)
LAG_RTOL = 1e-3
LAG_ITERATIONS = 20
LAG_CORRECTED = True
VARIANTS = ("package", "convex correction", "expanded corrected steps",
            "line minimum of cut steps", "lagged factor")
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


def _lagged(eq, counts):
    """Newton systems solved by CG preconditioned with the last definite factor (module doc);
    the package's own iteration (factorise, definite shift) wherever CG fails, meets negative
    curvature, or the phase is the plain polish."""
    from petsc4py import PETSc

    from hydrogel_dolfinx.solver.items import pattern_key

    jacobian, make_snes = eq._jacobian, eq._snes
    state = {"lag": False, "definite": False, "y": None}

    class Switch:  # the Newton step: CG's answer where it lagged, else the fresh factor's
        def apply(self, pc, b, x):
            if state["lag"]:
                state["y"].copy(x)
            else:
                eq.linear.solve(b, x)

    class Factor:  # the lagged preconditioner: the last definite factor of the matrix,
        def apply(self, pc, b, x):  # whose entries have changed since (PETSc would refactor)
            factor_pc = eq.linear.ksp.getPC()
            factor_pc.setReusePreconditioner(True)
            try:
                eq.linear.solve(b, x)
            finally:
                factor_pc.setReusePreconditioner(False)

    def shell(ksp_type, context):
        ksp = PETSc.KSP().create(eq.comm)
        ksp.setType(ksp_type)
        pc = ksp.getPC()
        pc.setType("python")
        pc.setPythonContext(context)
        return ksp

    outer, cg = shell("preonly", Switch()), shell("cg", Factor())
    cg.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
    cg.setTolerances(rtol=LAG_RTOL, atol=0.0, max_it=LAG_ITERATIONS)
    counts.update(krylov=0, krylov_s=0.0, lagged=0, fallbacks=0, indefinite=0)

    def snes_of(phase):
        snes = make_snes(phase)
        snes.setKSP(outer)
        return snes

    def wrapped(snes, x, A, P):
        state["lag"] = False
        eq._set_state(x)
        # the factor must be of A: a new pattern makes a new matrix, and a new phase's SNES
        # resets the operators of the KSP it was given
        if (eq._phase != 2 and state["definite"] and pattern_key(eq.items) == eq._pattern
                and eq.linear.ksp.getPC().getOperators()[0].handle == A.handle):
            eq.assemble_hessian(A)
            shift = eq.proximal_shift(snes.getFunctionNorm())
            eq.add_mass_shift(A, shift)
            F = snes.getFunction()[0]
            y = state["y"] = F.duplicate() if state["y"] is None else state["y"]
            cg.setOperators(A, A)
            t0 = time.perf_counter()
            # the package's own trials: the shift alone, then with the last correction /√10
            # (linalg.definite_shift), here by CG instead of a factorisation each
            extra = eq._last_correction / math.sqrt(10.0) if LAG_CORRECTED else 0.0
            for added in (0.0, extra)[:2 if extra > 0 else 1]:
                eq.add_mass_shift(A, added)
                cg.solve(F, y)
                counts["krylov"] += cg.getIterationNumber()
                counts["krylov_s"] = counts["krylov_s"] + time.perf_counter() - t0
                t0 = time.perf_counter()
                reason = cg.getConvergedReason()
                if reason > 0:
                    state["lag"] = True
                    counts["lagged"] += 1
                    counts["changed"] += 1
                    if added > 0:
                        eq._last_correction = added
                        eq.negative_curvature_seen += 1
                    eq.shifts.append(shift + added)
                    return
                if reason != PETSc.KSP.ConvergedReason.DIVERGED_INDEFINITE_MAT:
                    break
                counts["indefinite"] += 1
            counts["fallbacks"] += 1
        jacobian(snes, x, A, P)
        state["definite"] = eq._phase != 2 and not eq._linear_failed

    eq._jacobian = wrapped
    eq._snes = snes_of


def replay(run, snapshot: str, delta: float, variant: str) -> dict:
    """``STEPS`` compression steps of ``run`` from ``snapshot`` under ``variant``."""
    from newton_trace import model_retries

    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.relaxation import relax
    from hydrogel_dolfinx.protocols.tangent import compression_tangent, predicted_start

    model = PackingModel.from_run(run, state=run / "snapshots" / f"{snapshot}.npz")
    eq = model.solver
    counts = {"changed": 0, "factorisation_s": 0.0}
    factorise = eq.linear.factorise

    def timed(A):  # the Newton solves' numeric factorisations, timed
        t0 = time.perf_counter()
        try:
            return factorise(A)
        finally:
            counts["factorisation_s"] += time.perf_counter() - t0

    eq.linear.factorise = timed
    # the SNES objects bind the callbacks when first made: wrap them before the first solve
    if variant == "convex correction":
        _convex(eq, model.contact.kernel, counts)
    elif variant == "expanded corrected steps":
        _expanded(eq, counts)
    elif variant == "line minimum of cut steps":
        eq.cut_search = "minimum"  # the package's option (--cut-search minimum)
    elif variant == "lagged factor":
        _lagged(eq, counts)
    steps = []
    try:
        if not model.equilibrate().converged:
            raise harness.HarnessError(f"{run}/{snapshot}: the snapshot does not re-equilibrate")
        retries = model_retries(run)
        for _ in range(STEPS):
            w = compression_tangent(model)
            u0, box0 = model.get_state()
            step, spent, rejected, t0 = delta, 0, 0, time.perf_counter()
            numeric = eq.linear.numeric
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
                          "factorisations": eq.linear.numeric - numeric,
                          "pressure": model.observables()["pressure"] if ok else None})
            print(f"  {variant}: {spent} its, {rejected} rejected, "
                  f"{'ok' if ok else 'FAILED'}", flush=True)
            if not ok:
                break
    finally:
        model.close()
    return {"steps": steps, "changed": counts["changed"] + eq.cut_minima,
            **{k: v for k, v in counts.items() if k != "changed"}}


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
            factors = [s.get("factorisations") for s in steps]
            ref_factors = [p.get("factorisations") for p in package["steps"][:len(steps)]]
            counted = None not in factors and None not in ref_factors
            factorised = (f"{sum(factors)} ({sum(factors) / sum(ref_factors):.2f})"
                          if counted else "—")
            rows.append([f"{source}, {snapshot}", f"{c['delta']:g}", variant,
                         f"{len(done)} of {STEPS}", sum(s.get("rejected", 0) for s in steps),
                         ", ".join(str(s["iterations"]) for s in steps),
                         f"{its} ({its / ref:.2f})" if ref else its, factorised,
                         c.get("krylov", 0) if counted else "—",
                         f"{c['factorisation_s']:.1f}" if "factorisation_s" in c else "—",
                         f"{c.get('krylov_s', 0.0):.1f}" if "factorisation_s" in c else "—",
                         c["changed"],
                         f"{same} of {len(steps)}",
                         f"{sum(s['wall_s'] for s in steps):.1f}"])
    lines = [f"From snapshots of the contact-model runs (smooth barrier, 16 particles; h = "
             f"0.07 unless named); {STEPS} consecutive steps of the run's own δ under each "
             f"variant, a failed one halved up to {HALVINGS} times; machine "
             f"{harness.machines_line(data)}. Newton its: per step, its failed solves "
             "included (a step failing at every halving ends the replay); in all: their sum, "
             "and in brackets over the package's on the same steps. Factorisations: "
             "numeric LDLᵀ of the Newton solves (inertia checks and the tangent predictor "
             "use their own; '—': not counted in that replay), and in brackets over the "
             "package's; CG: the lagged factor's Krylov iterations, each one triangular "
             "solve; the time of each, within the steps' wall. Changed: Newton "
             "iterations whose step the variant changed. Same "
             f"state: steps ending within {SAME_STATE:g} of the package's Π. Wall: the "
             "steps' own time on the machine as loaded as it was (the convex correction "
             "also pays for the package's shift search before it refactorises).", "",
             *harness.table(["source", "δ", "variant", "converged", "rejected",
                             "Newton its per step",
                             "in all (÷ package)", "factorisations (÷ package)", "CG",
                             "factorising (s)", "CG (s)",
                             "changed", "same state", "wall (s)"],
                            rows), ""]
    return [harness.write_report(harness.output_dir(NAME) / f"{NAME}.md", lines,
                                 force=args.force)]


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report))
