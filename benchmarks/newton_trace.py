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

    python benchmarks/newton_trace.py            # needs the run folders below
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

    eq._precheck = traced_precheck
    modes: list[dict] = []

    def monitor(phase, it, fnorm):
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
    s = math.exp(-delta)
    model.deform_affine([s, s])
    fraction = predicted_start(model, delta, w)
    t0 = time.perf_counter()
    solving[0] = True
    result, negative, iterations = relax(model, retries=0)
    solving[0] = False
    wall = time.perf_counter() - t0 - sum(m["wall_s"] for m in modes)  # the solve's own
    out = {"pressure_start": pressure, "predictor_fraction": fraction,
           "converged": bool(result.converged and negative == 0), "reason": int(result.reason),
           "iterations": iterations, "wall_s": wall, "dofs": model.statistics()["dofs"],
           "pressure_end": model.observables()["pressure"] if result.converged else None,
           "trace": {k: [t[k] for t in trace] for k in ("phase", "fnorm", "shift", "allowed")},
           "modes": modes}
    model.close()
    return out


def run(args) -> None:
    from mpi4py import MPI

    if MPI.COMM_WORLD.size > 1:
        raise harness.HarnessError("newton_trace.py runs on one process (mode_location)")
    data = harness.read_data(NAME, required=False) or {"benchmark": NAME, "cases": {}}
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
             "the J > 1 domain) allowed less than the whole Newton step.", ""]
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
    figure = _figure(cases, OUT / f"{NAME}.png")
    return [harness.write_report(OUT / f"{NAME}.md", lines, args.force), figure]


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


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report))
