"""Where a compression step's Newton iterations go: one step replayed, iteration by iteration.

Below Π ≈ 3 NkT a 36-particle smooth-barrier state takes 30–160 Newton iterations, above it
3 (``ensemble_barrier``). This replays one compression step of a finished run — from its
snapshot, with the run's own start (affine map plus tangent predictor) and step δ — and
records at every iteration ‖∇E‖, the mass-weighted shift of the linear system (the
proximal shift plus the inertia correction, which is what an indefinite Hessian costs) and
the fraction of the step the items allow (the barrier's continuous collision detection and
the J > 1 domain). Each barrier step is replayed twice: with the exact Hessian (the
package's) and with each contact pair's 6×6 Hessian block projected to positive
semi-definite (``SmoothPeriodicBarrier.hessian(project=True)``), the convex surrogate
with which IPC avoids indefinite systems. A node-pair step at the same φ is the contrast.

Where the collision-free step cuts a Newton step, the energy line search may cut it again;
the trace keeps the share it kept, and at every energy-phase iteration the energy along the
allowed step split into the network's change and the contact's, beside the contact's own
quadratic model, and the part of the contact's change from pairs beyond d̂ at the start (a
contact the Newton model does not see yet).

``--limits`` replays instead the first two low-pressure snapshots (φ = 1.5, 1.73; Π ≈ 1.2–2.2)
of every barrier member, each with its run's own step δ and saddle escapes, under three step
limits of the smooth barrier (``contact.smooth_barrier.WEDGE_STEP``, ``ACTIVATION``): the
package's collision-free step; also stopped at the wedge behind a convex corner; also
keeping a pair now beyond d̂ from coming closer than 0.9 d̂ in one step.

    python benchmarks/newton_trace.py            # needs the run folders below
    python benchmarks/newton_trace.py --limits [--members N]  # ensemble_barrier's members
    python benchmarks/newton_trace.py --report-only

The source runs are members of ``ensemble_barrier`` and ``ensemble_statistics``
(``benchmarks/output/<name>/runs/…``, not committed): run those members first.
"""

from __future__ import annotations

import math
import time

import harness
import numpy as np

NAME = "newton_trace"
OUT = harness.output_dir(NAME)
# (case, source run under benchmarks/output, snapshot, step δ: about the run's own there)
CASES = (
    ("barrier, Π ≈ 2", "ensemble_barrier/runs/n6_nomega1_754_seed1", "phi_1.730", 0.004),
    ("barrier, Π ≈ 4", "ensemble_barrier/runs/n6_nomega1_754_seed1", "phi_2.100", 0.01),
    ("node pairs, Π ≈ 2", "ensemble_statistics/runs/n6_nomega1_754_seed4", "phi_1.730", 0.004),
)
BIG_SHIFT = 1.0  # a correction this large (× M) makes the step a damped gradient step
ZERO = 1e-8  # |λ| below this is a rigid mode at round-off (linalg.ZERO_MODE_SHIFT)
NODE_MODE = 0.1  # a mode with this share on one node is a contact's, not a particle's
# the step variants of --limits: label -> (WEDGE_STEP, ACTIVATION, the energy line search's
# order: None the package's cubic backtracking, 1 plain halving)
LIMITS = {"collision-free step (package)": (False, None, None),
          "and the wedge": (True, None, None),
          "and activation at 0.9 d̂": (True, 0.9, None),
          "halving line search": (False, None, 1),
          "halving line search, activation at 0.9 d̂": (True, 0.9, 1)}
# measured on the first steps only: the wedge alone never saved an iteration there
FIRST_STEPS_ONLY = {"and the wedge": 7}
LIMIT_SNAPSHOTS = ("phi_1.500", "phi_1.730")


def mode_location(model, v) -> dict:
    """Where a mode lives (serial): its share on the largest node and particle (mass-weighted
    squared amplitude), its participation ratio over the nodes (1/nodes: one node; ~1: spread
    evenly), and how much of it on that particle is a rigid motion of it (two translations
    and the rotation about its centroid, mass-weighted least squares), the rotation alone."""
    m = model.solver.mass.array_r.reshape(-1, 2)[:, 0]
    vv = v.array_r.reshape(-1, 2)
    a = m * np.sum(vv**2, axis=1)
    owner = model.particle_of_dof[: a.size]
    per_particle = np.bincount(owner, a, model.packing.n_particles)
    sel = owner == np.argmax(per_particle)
    x = model.X[: a.size][sel] + model.u.x.array.reshape(-1, 2)[: a.size][sel]
    r = x - np.average(x, axis=0, weights=m[sel])
    w = np.sqrt(m[sel])[:, None]
    one, zero = np.ones(len(r)), np.zeros(len(r))
    rigid = np.stack([(np.c_[one, zero] * w).ravel(), (np.c_[zero, one] * w).ravel(),
                      (np.c_[-r[:, 1], r[:, 0]] * w).ravel()], axis=1)
    y = (vv[sel] * w).ravel()
    coef = np.linalg.lstsq(rigid, y, rcond=None)[0]
    return {"node_share": float(a.max() / a.sum()), "particle": int(np.argmax(per_particle)),
            "particle_share": float(per_particle.max() / a.sum()),
            "participation": float(a.sum() ** 2 / (a.size * np.sum(a**2))),
            "rigid_share": float(np.sum((rigid @ coef) ** 2) / (y @ y)),
            "rotation_share": float(np.sum((rigid[:, 2] * coef[2]) ** 2) / (y @ y))}


def replay(run, snapshot: str, delta: float, project: bool) -> dict:
    """One compression step of ``run`` from ``snapshot``, traced (module docstring)."""
    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.relaxation import relax
    from hydrogel_dolfinx.protocols.tangent import compression_tangent, predicted_start

    model = PackingModel.from_run(run, state=run / "snapshots" / f"{snapshot}.npz")
    eq = model.solver
    trace: list[dict] = []
    precheck = eq._precheck  # the SNES objects bind it when first made: wrap it before

    def traced_precheck(x, y):
        before = y.norm()
        precheck(x, y)
        trace[-1]["allowed"] = y.norm() / before if before > 0 else 1.0
        trace[-1]["_from"], trace[-1]["_norm"] = x.array_r.copy(), y.norm()
        if eq._phase == 1 and hasattr(model.contact, "kernel"):  # the barrier's pairs
            t = time.perf_counter()
            trace[-1] |= step_energy(model, x, y)
            probes.append(time.perf_counter() - t)

    eq._precheck = traced_precheck
    modes: list[dict] = []
    probes: list[float] = []  # the time of step_energy, not the solve's

    def monitor(phase, it, fnorm):
        if trace and "_from" in trace[-1]:  # the share of the allowed step the search kept
            last = trace[-1]
            moved = np.linalg.norm(eq._snes_of[phase].getSolution().array_r - last.pop("_from"))
            last["kept"] = float(moved / last.pop("_norm")) if last["_norm"] > 0 else 1.0
        shift = float(eq.shifts[-1]) if it else 0.0
        trace.append({"phase": phase, "fnorm": float(fnorm), "shift": shift, "allowed": 1.0})
        if solving[0] and not project and phase == 1:
            t = time.perf_counter()
            lam, v = eq.lowest_mode()  # at the iterate the step reached (its residual is fnorm)
            modes.append({"iteration": len(trace) - 1, "eigenvalue": lam}
                         | mode_location(model, v) | {"wall_s": time.perf_counter() - t})
            v.destroy()

    eq.monitor = monitor
    solving = [False]  # within the step's solves (not the state's inertia and tangent)
    if project:
        kernel, state_factor = model.contact.kernel, eq.state_factor
        exact = kernel.hessian
        # the energy phase only: the polish and every inertia check keep the exact one
        kernel.hessian = lambda: exact(project=solving[0] and eq._phase == 1)

        def exact_state_factor(*a, **k):
            held, solving[0] = solving[0], False
            try:
                return state_factor(*a, **k)
            finally:
                solving[0] = held

        eq.state_factor = exact_state_factor
    settle = model.equilibrate()  # the snapshot is an equilibrium: 0 or 1 iterations
    if not settle.converged:
        raise harness.HarnessError(f"{run}/{snapshot}: the snapshot does not re-equilibrate")
    pressure = model.observables()["pressure"]
    w = compression_tangent(model)
    trace.clear()
    probes.clear()
    s = math.exp(-delta)
    model.deform_affine([s, s])
    fraction = predicted_start(model, delta, w)
    t0 = time.perf_counter()
    solving[0] = True
    result, negative, iterations = relax(model, retries=0)
    solving[0] = False
    wall = (time.perf_counter() - t0 - sum(m["wall_s"] for m in modes)
            - sum(probes))  # the solve's own
    out = {"pressure_start": pressure, "predictor_fraction": fraction,
           "converged": bool(result.converged and negative == 0), "reason": int(result.reason),
           "iterations": iterations, "wall_s": wall, "dofs": model.statistics()["dofs"],
           "pressure_end": model.observables()["pressure"] if result.converged else None,
           "trace": {k: [t.get(k) for t in trace]
                     for k in ("phase", "fnorm", "shift", "allowed", "kept", "network",
                               "contact", "contact_model", "contact_beyond")},
           "modes": modes}
    model.close()
    return out


def step_energy(model, x, y) -> dict:
    """Along the allowed step ``x − y`` (serial): the network's energy change and the
    contact's, the contact's quadratic model of its change (its gradient and Hessian at
    ``x``) and the part of its change from pairs beyond d̂ at ``x``; +inf where the end is
    outside the model, None where the candidate pairs were rebuilt on the way."""
    from dolfinx import fem

    eq, kernel = model.solver, model.contact.kernel
    eq._set_state(x)
    eq._step.x.petsc_vec.array[:] = -y.array_r
    eq._step.x.scatter_forward()
    s = model.contact.surface.values(eq._step).reshape(-1)
    g, H = kernel.gradient().reshape(-1), kernel.hessian()
    d0, f0 = kernel._pair_terms(0)[0].copy(), kernel._scale() * kernel._pair_terms(0)[2]
    pairs, net0 = kernel._cv.copy(), fem.assemble_scalar(eq._E_change)
    out = {"contact_model": float(g @ s + 0.5 * s @ (H @ s))}
    end = x.copy()
    end.axpy(-1.0, y)
    eq._set_state(end)
    if not eq.admissible():
        out |= {"network": math.inf, "contact": math.inf, "contact_beyond": math.inf}
    else:
        f1 = kernel._scale() * kernel._pair_terms(0)[2]
        same = kernel._cv.shape == pairs.shape and bool(np.all(kernel._cv == pairs))
        out |= {"network": float(fem.assemble_scalar(eq._E_change) - net0),
                "contact": float(f1.sum() - f0.sum()),
                "contact_beyond": float(np.sum((f1 - f0)[d0 > kernel.law.dhat]))
                if same else None}
    end.destroy()
    eq._set_state(x)
    return out


def _row_after(run, snapshot: str) -> dict:
    """The row of the run's compression.csv of the step from the state of ``snapshot``
    (phi_X: the first state at φ ≥ X): its δ and its Newton iterations."""
    import csv

    phi = float(snapshot.split("_")[1])
    with open(run / "compression.csv") as f:
        rows = list(csv.DictReader(f))
    at = next(i for i, r in enumerate(rows) if float(r["phi"]) >= phi - 1e-9)
    return {"delta": float(rows[at + 1]["step_delta"]),
            "iterations": int(rows[at + 1]["snes_iterations"])}


def model_prefix() -> str:
    """The PETSc options prefix of the package's solver (Equilibrium's default)."""
    import inspect

    from hydrogel_dolfinx.solver.minimiser import Equilibrium

    return inspect.signature(Equilibrium).parameters["prefix"].default


def model_retries(run) -> int:
    """The saddle escapes per step the run was made with (its run.json)."""
    import json

    config = json.loads((run / "run.json").read_text())
    return int(config["parameters"]["control"]["saddle_retries"])


def replay_limited(run, snapshot: str, delta: float, limit: tuple) -> dict:
    """One compression step of ``run`` from ``snapshot`` as the protocol takes it (affine map,
    tangent predictor, relaxation with its saddle escapes) under the step ``limit``."""
    from petsc4py import PETSc

    from hydrogel_dolfinx.contact import smooth_barrier
    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.relaxation import relax
    from hydrogel_dolfinx.protocols.tangent import compression_tangent, predicted_start

    wedge, activation, order = limit
    option = f"{model_prefix()}p1_snes_linesearch_order"
    if order is not None:  # read when the model's SNES is made: at its first solve
        PETSc.Options()[option] = order
    model = PackingModel.from_run(run, state=run / "snapshots" / f"{snapshot}.npz")
    try:
        try:
            settled = model.equilibrate().converged
        finally:
            if order is not None:
                PETSc.Options().delValue(option)
        used = model.solver._snes_of[1].getLineSearch().getOrder()
        if order is not None and used != order:
            raise harness.HarnessError(f"the line search's order is {used}, not {order}")
        if not settled:
            raise harness.HarnessError(f"{run}/{snapshot}: the snapshot does not re-equilibrate")
        w = compression_tangent(model)
        s = math.exp(-delta)
        model.deform_affine([s, s])
        predicted_start(model, delta, w)
        saved = smooth_barrier.WEDGE_STEP, smooth_barrier.ACTIVATION
        smooth_barrier.WEDGE_STEP, smooth_barrier.ACTIVATION = wedge, activation
        t0 = time.perf_counter()
        try:
            result, negative, iterations = relax(model, model_retries(run))
        finally:
            smooth_barrier.WEDGE_STEP, smooth_barrier.ACTIVATION = saved
        ok = bool(result.converged and negative == 0)
        return {"converged": ok, "iterations": iterations, "wall_s": time.perf_counter() - t0,
                "pressure": model.observables()["pressure"] if ok else None,
                "energy": result.energy if ok else None}
    finally:
        model.close()


def run_limits(data: dict, count: int | None = None) -> None:
    import json

    members = sorted(p for p in (harness.OUTPUT / "ensemble_barrier" / "runs").glob("n6_*_seed*")
                     if p.is_dir() and not p.name.startswith("plain"))
    members = [p for p in members if all((p / "snapshots" / f"{s}.npz").exists()
                                         for s in LIMIT_SNAPSHOTS)
               and json.loads((p / "run.json").read_text())["status"] == "completed"][:count]
    if not members:
        raise harness.HarnessError("no barrier member with the snapshots "
                                   f"{LIMIT_SNAPSHOTS}: run ensemble_barrier.py first")
    limits = data.setdefault("limits", {})
    for r in limits.values():  # entries made before the run's own count was kept with them
        path = harness.OUTPUT / "ensemble_barrier" / "runs" / r["member"]
        if "run_iterations" not in r and path.exists():
            r["run_iterations"] = _row_after(path, r["snapshot"])["iterations"]
    harness.write_data(NAME, data)
    for path in members:
        for snapshot in LIMIT_SNAPSHOTS:
            row = _row_after(path, snapshot)
            delta = row["delta"]
            for label, limit in LIMITS.items():
                key = f"{path.name}/{snapshot}/{label}"
                done = sum(r["limit"] == label for r in limits.values())
                if key in limits or done >= FIRST_STEPS_ONLY.get(label, math.inf):
                    continue
                r = replay_limited(path, snapshot, delta, limit)
                limits[key] = {"member": path.name, "snapshot": snapshot, "delta": delta,
                               "limit": label, "run_iterations": row["iterations"]} | r
                print(f"{key}: {r['iterations']} its, {r['wall_s']:.1f} s, "
                      f"{'ok' if r['converged'] else 'FAILED'}", flush=True)
                data["machine"] = harness.machine()
                harness.write_data(NAME, data)


def run(args) -> None:
    from mpi4py import MPI

    if MPI.COMM_WORLD.size > 1:
        raise harness.HarnessError("newton_trace.py runs on one process (mode_location)")
    data = harness.read_data(NAME, required=False) or {"benchmark": NAME, "cases": {}}
    if args.limits:
        run_limits(data, args.members)
        return
    for case, source, snapshot, delta in CASES:
        path = harness.OUTPUT / source
        if not (path / "snapshots" / f"{snapshot}.npz").exists():
            raise harness.HarnessError(f"{harness.relative(path)}: no {snapshot} snapshot; "
                                       "run that member of its ensemble first")
        for project in ((False, True) if case.startswith("barrier") else (False,)):
            key = f"{case}, {'projected' if project else 'exact'} Hessian"
            print(f"== {key}", flush=True)
            r = replay(path, snapshot, delta, project)
            data["cases"][key] = {"source": source, "snapshot": snapshot, "delta": delta,
                                  "project": project} | r
            data["machine"] = harness.machine()
            harness.write_data(NAME, data)


def summary(r: dict) -> list:
    t = r["trace"]
    phase1 = [i for i, p in enumerate(t["phase"]) if p == 1][1:]  # iteration 0 has no step
    shifts = np.array([t["shift"][i] for i in phase1]) if phase1 else np.zeros(0)
    allowed = np.array([t["allowed"][i - 1] for i in phase1]) if phase1 else np.zeros(0)
    fn = t["fnorm"]
    return [f"{r['pressure_start']:.3g}", f"{r['delta']:g}", f"{r['predictor_fraction']:g}",
            "yes" if r["converged"] else f"no ({r['reason']})", r["iterations"], len(phase1),
            f"{np.mean(shifts > BIG_SHIFT):.0%}" if shifts.size else "—",
            f"{np.median(shifts):.2g}" if shifts.size else "—",
            f"{shifts.max():.2g}" if shifts.size else "—",
            f"{np.mean(allowed < 1):.0%}" if allowed.size else "—",
            f"{np.median(allowed[allowed < 1]):.2f}" if np.any(allowed < 1) else "—",
            f"{fn[0]:.2e} → {fn[-1]:.2e}", f"{r['wall_s']:.1f}"]


def report(args) -> list:
    data = harness.read_data(NAME)
    cases = data["cases"]
    lines = [f"One compression step replayed from a snapshot of a 36-particle run, NΩ = 1/754, "
             f"default mesh ({harness.machines_line(data)}); the run's own start (affine map "
             "plus tangent predictor) and about its own step δ. Shift: the multiple of the "
             "lumped mass added to the Hessian at an energy-phase iteration (the proximal "
             "shift, ~‖∇E‖, plus the inertia correction where the Hessian is indefinite); "
             f"large: above {BIG_SHIFT:g}. Cut: the items (the barrier's collision-free step, "
             "the J > 1 domain) allowed less than the whole Newton step. Wall: the solve's own "
             "time (without the eigenpairs and the energy probes) on the machine as loaded as it "
             "was: it compares the steps of one measurement, not machines.", ""]
    lines += harness.table(
        ["step", "Π at start", "δ", "predictor share", "converged", "Newton its",
         "energy-phase its", "large shift", "median shift", "largest shift", "cut steps",
         "median share allowed", "‖∇E‖ first → last", "wall (s)"],
        ([k, *summary(r)] for k, r in cases.items()))
    lines += ["", "The lowest eigenpair of the exact Hessian, H v = λ M v, at every energy-phase "
              "iterate of the exact solves (SLEPc; its time is not in the wall column above), "
              f"where λ < −{ZERO:g} (below, λ is the global translation at round-off). Two "
              f"kinds: at a contact, where one node carries {NODE_MODE:g} of the mode or more "
              "(mass-weighted squared amplitude; the rest on the node's neighbours, shared by "
              "the two particles of the contact), and of a particle, spread over the nodes of "
              "one particle. Particle share: the mode's largest share on one particle; "
              "rotation (rigid motion): the share of the mode on that particle that is its "
              "rigid rotation (its rigid motion, translations included). Shift after: the "
              "shift of the step taken from that iterate; particles: how many different "
              "particles carry the particle modes.", ""]
    lines += harness.table(
        ["step", "iterates", "contact modes", "their λ", "particle share", "shift after",
         "particle modes", "their λ", "particle share", "shift after",
         "its rotation (rigid motion): median", "particles"],
        (_mode_row(k, r) for k, r in cases.items() if r["modes"]))
    if any(r["trace"].get("kept") for r in cases.values()):
        lines += ["", "Along the allowed step of every energy-phase iteration that the items cut "
                  "(exact Hessian): the share of it the energy line search kept (|x₊ − x| over "
                  "the allowed step), how often its end lay outside the model (a vertex in the "
                  "wedge behind a convex corner, where the barrier is infinite: the search "
                  "meets +∞ first), and where it did not, the energy change at its end: the "
                  "network's, the contact's, the contact's own quadratic model of it (what the "
                  "Newton step expects), and the share of the contact's rise from pairs beyond "
                  "d̂ at the start, which the Newton model does not see.", ""]
        lines += harness.table(
            ["step", "cut steps", "median share kept", "kept ≤ 0.1", "end outside the model",
             "network change: median", "contact change: median", "contact model: median",
             "rise from pairs beyond d̂: median"],
            (_line_search_row(k, r) for k, r in cases.items()
             if not r["project"] and r["trace"].get("kept")))
    if data.get("limits"):
        lines += ["", *_limit_lines(data["limits"])]
    figure = _figure(cases, OUT / f"{NAME}.png")
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force), figure]


def _line_search_row(key: str, r: dict) -> list:
    t = r["trace"]
    cut = [i for i, (p, a) in enumerate(zip(t["phase"], t["allowed"], strict=True))
           if p == 1 and a < 1.0 and t["kept"][i] is not None]
    if not cut:
        return [key, "0", *["—"] * 7]
    kept = np.array([t["kept"][i] for i in cut])
    finite = [i for i in cut if t["network"][i] is not None and math.isfinite(t["network"][i])]

    def med(name):
        v = [t[name][i] for i in finite if t[name][i] is not None]
        return f"{np.median(v):.2g}" if v else "—"

    beyond = [t["contact_beyond"][i] / t["contact"][i] for i in finite
              if t["contact_beyond"][i] is not None and t["contact"][i] > 0]
    return [key, str(len(cut)), f"{np.median(kept):.2f}", f"{np.mean(kept <= 0.1):.0%}",
            f"{len(cut) - len(finite)} of {len(cut)}", med("network"), med("contact"),
            med("contact_model"), f"{np.median(beyond):.0%}" if beyond else "—"]


def _limit_lines(limits: dict) -> list:
    """Per step variant over the replayed steps: how many converged, and on the steps both it
    and the package's variant converged, the Newton iterations against the package's."""
    by: dict = {}
    for r in limits.values():
        by.setdefault(r["limit"], {})[(r["member"], r["snapshot"])] = r
    base = by.get(next(iter(LIMITS)), {})
    lines = ["Step variants of the smooth barrier (`--limits`): the low-pressure steps of the "
             f"barrier members (snapshots {', '.join(LIMIT_SNAPSHOTS)}: Π ≈ 1.2–2.2), each "
             "replayed as its run took it (affine map, tangent predictor, its δ and saddle "
             "escapes) under each variant; the package's variant repeats the run's own "
             "iterations. On the steps both converged: the sums of Newton iterations, their "
             "ratio (what the time follows), the geometric mean and range of the per-step "
             "ratios, the steps with fewer and more iterations, and the steps ending in the "
             "package's state (Π within 1e-6).", ""]
    repeated = [r["iterations"] == r.get("run_iterations") for r in base.values()]
    lines[-2] += (f" The package's replays repeat their run's iteration count at "
                  f"{sum(repeated)} of {len(repeated)} steps.")
    rows = []
    for label in LIMITS:
        steps = by.get(label, {})
        if not steps:
            continue
        both = [k for k, r in steps.items()
                if r["converged"] and k in base and base[k]["converged"]]
        mine = np.array([steps[k]["iterations"] for k in both], dtype=float)
        theirs = np.array([base[k]["iterations"] for k in both], dtype=float)
        ratio = mine / theirs
        same = sum(abs(steps[k]["pressure"] / base[k]["pressure"] - 1) < 1e-6 for k in both)
        rows.append([label, f"{sum(r['converged'] for r in steps.values())} of {len(steps)}",
                     f"{mine.sum():.0f} / {theirs.sum():.0f}",
                     f"{mine.sum() / theirs.sum():.2f}",
                     f"{np.exp(np.log(ratio).mean()):.2f} ({ratio.min():.2f}–{ratio.max():.2f})",
                     f"{np.sum(mine < theirs)} / {np.sum(mine > theirs)}",
                     f"{same} of {len(both)}"])
    return lines + harness.table(
        ["variant", "converged", "Newton its: variant / package", "ratio of sums",
         "per-step ratio: geometric mean (range)", "fewer / more", "same state"], rows)


def _kinds(r: dict) -> dict:
    """The negative modes of a trace by kind: at a contact (one or two nodes carry a tenth of
    the mode or more) or of a particle (spread over one particle's nodes); the global
    translation (|λ| at round-off) is no instability and is left out."""
    out: dict = {"contact": [], "particle": []}
    for x in r["modes"]:
        if x["eigenvalue"] < -ZERO:
            out["contact" if x["node_share"] >= NODE_MODE else "particle"].append(x)
    return out


def _mode_row(key: str, r: dict) -> list:
    kinds, t = _kinds(r), r["trace"]["shift"]

    def cells(modes, rotation: bool):
        if not modes:
            return ["0", "—", "—", "—"] + (["—", "—"] if rotation else [])
        lam = np.array([x["eigenvalue"] for x in modes])
        after = [t[x["iteration"] + 1] for x in modes if x["iteration"] + 1 < len(t)]
        share = np.median([x["particle_share"] for x in modes])
        out = [str(len(modes)), f"{lam.max():.2g} … {lam.min():.2g}", f"{share:.2f}",
               f"{np.median(after):.2g}" if after else "—"]
        if rotation:
            rot = np.array([x["rotation_share"] for x in modes])
            rig = np.array([x["rigid_share"] for x in modes])
            out.append(f"{np.median(rot):.2f} ({np.median(rig):.2f})")
            out.append(str(len({x["particle"] for x in modes})))
        return out

    return [key, len(r["modes"]), *cells(kinds["contact"], False),
            *cells(kinds["particle"], True)]


def _figure(cases: dict, path):
    fig = harness.figure(figsize=(10.5, 4.0), layout="constrained")
    ax, bx = fig.subplots(1, 2)
    for k, r in cases.items():
        t = r["trace"]
        its = np.arange(len(t["fnorm"]))
        ax.semilogy(its, t["fnorm"], lw=1, label=k)
        line, = bx.semilogy(its[1:], np.maximum(t["shift"][1:], 1e-8), lw=0.8, label=k)
        neg = [(x["iteration"], -x["eigenvalue"]) for x in r["modes"] if x["eigenvalue"] < -ZERO]
        if neg:
            bx.plot(*zip(*neg, strict=True), "x", ms=3, color=line.get_color(),
                    label=f"{k}: −λ_min where < 0")
    ax.set_xlabel("Newton iteration (both phases)")
    ax.set_ylabel("‖∇E‖")
    ax.legend(fontsize="x-small", frameon=False)
    bx.axhline(BIG_SHIFT, color="0.5", ls=":", lw=0.8)
    bx.set_xlabel("Newton iteration")
    bx.set_ylabel("shift / M (proximal + inertia correction)")
    bx.legend(fontsize="xx-small", frameon=False)
    for a in (ax, bx):
        a.grid(alpha=0.3)
    return harness.save_figure(fig, path)


def options(p) -> None:
    p.add_argument("--limits", action="store_true",
                   help="replay the barrier members' low-pressure steps under the step limits")
    p.add_argument("--members", type=int, default=None,
                   help="with --limits: only the first this many members (by name)")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
