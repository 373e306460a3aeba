"""Solvers side by side: SNES Newton (the package) against gradient descent, FIRE and L-BFGS.

Same discretisation, same start, same energy and gradient code, same target ‖∇E‖₂ ≤ atol:

* **newton** — :class:`hydrogel_dolfinx.solver.Equilibrium` (SNES, MUMPS LDLᵀ, energy line
  search and the safeguards described there);
* **gd** — gradient descent preconditioned by the lumped mass, ``x ← x − η M⁻¹∇E``, with
  an Armijo backtracking on the energy and ``η`` grown ×1.5 after each accepted step (the
  paper's method, given a line search so that it cannot diverge);
* **fire** — FIRE (inertial relaxation with velocity mixing and adaptive time step; masses =
  lumped mass), restarted from rest whenever the power ``−∇E·v`` turns negative or a step
  leaves the domain;
* **lbfgs** — scipy's L-BFGS-B on the same energy and gradient (no bounds).

Two starts from one equilibrium (16 particles, NΩ = 1/133, Π ≈ 4 NkT): (a) a compression
step ``x → e^−δ x``, δ = 0.01, of every node and the cell; (b) the μ shear step
``x → (1 + ε)x, y → (1 − ε)y``, ε = 1e-4. Each method gets the same wall-time budget; the
table gives the wall time to the tolerance (or the residual reached), energy and gradient
evaluations, and the final energy relative to Newton's. Serial only.

    python benchmarks/solvers.py [--budget 120] [--out benchmarks/output/solvers]
"""

# isort: off
import hydrogel_dolfinx  # noqa: F401  (loads the DOLFINx wheel's libraries first)

# isort: on
import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from hydrogel_dolfinx.analysis.shear import PackingStrain
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

CONFIG = PackingConfig(n=4, seed=1, n_omega=1 / 133, surface_spacing=0.1)  # coarse, R = 6h
PRESSURE = 4.0
DELTA = 0.01
EPS = 1e-4


class Counted:
    """Energy and gradient of the model at a flat dof vector, with evaluation counts and a
    (wall time, residual) history."""

    def __init__(self, model: PackingModel):
        self.model = model
        self.solver = model.solver
        self.n_energy = 0
        self.n_gradient = 0
        self.t0 = time.perf_counter()
        self.history: list[tuple[float, float]] = []

    def _set(self, x: np.ndarray) -> None:
        self.model.u.x.array[:] = x
        self.model.u.x.scatter_forward()
        self.solver.refresh()

    def energy(self, x: np.ndarray) -> float:
        self._set(x)
        self.n_energy += 1
        return self.solver.energy()

    def gradient(self, x: np.ndarray) -> np.ndarray:
        self._set(x)
        self.n_gradient += 1
        g = self.solver.assemble_residual().array.copy()
        self.history.append((time.perf_counter() - self.t0, float(np.linalg.norm(g))))
        return g

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


def run_newton(model: PackingModel, budget: float) -> dict:
    c = Counted(model)
    solver = model.solver
    energy, residual = solver.energy, solver.assemble_residual

    def counted_energy():
        c.n_energy += 1
        return energy()

    def counted_residual(b=None):
        c.n_gradient += 1
        out = residual(b)
        c.history.append((c.elapsed(), out.norm()))
        return out

    solver.energy, solver.assemble_residual = counted_energy, counted_residual
    try:
        result = solver.solve()
    finally:
        del solver.energy, solver.assemble_residual
    return _summary(c, model.u.x.array.copy(), solver.atol, extra={
        "converged": bool(result.converged), "iterations": result.iterations})


def run_gd(model: PackingModel, budget: float) -> dict:
    c = Counted(model)
    m = _mass(model)
    x = model.u.x.array.copy()
    e, g = c.energy(x), c.gradient(x)
    eta = 1e-3
    atol = model.solver.atol
    while np.linalg.norm(g) > atol and c.elapsed() < budget:
        d = -g / m
        slope = float(g @ d)
        while True:
            trial = x + eta * d
            et = c.energy(trial)
            if et <= e + 1e-4 * eta * slope:
                break
            eta *= 0.5
            if eta < 1e-14:
                break
        if eta < 1e-14:
            break
        x, e = trial, et
        g = c.gradient(x)
        eta *= 1.5
    return _summary(c, x, atol)


def run_fire(model: PackingModel, budget: float) -> dict:
    c = Counted(model)
    m = _mass(model)
    x = model.u.x.array.copy()
    v = np.zeros_like(x)
    g = c.gradient(x)
    dt, dt_max, alpha0 = 0.05, 1.0, 0.1
    alpha, since_reset = alpha0, 0
    atol = model.solver.atol
    while np.linalg.norm(g) > atol and c.elapsed() < budget:
        f = -g
        power = float(f @ v)
        if power > 0:
            fn, vn = np.linalg.norm(f), np.linalg.norm(v)
            v = (1 - alpha) * v + alpha * vn * f / max(fn, 1e-300)
            since_reset += 1
            if since_reset > 5:
                dt, alpha = min(1.1 * dt, dt_max), 0.99 * alpha
        else:
            v[:] = 0.0
            dt, alpha, since_reset = 0.5 * dt, alpha0, 0
        v = v + dt * f / m  # semi-implicit Euler
        trial = x + dt * v
        if not np.isfinite(c.energy(trial)):  # outside the domain: back off, restart at rest
            v[:] = 0.0
            dt, alpha, since_reset = 0.5 * dt, alpha0, 0
            continue
        x = trial
        g = c.gradient(x)
    return _summary(c, x, atol)


def run_lbfgs(model: PackingModel, budget: float) -> dict:
    from scipy.optimize import minimize

    c = Counted(model)
    atol = model.solver.atol
    big = 1e300

    def fun(x):
        e = c.energy(x)
        g = c.gradient(x)
        return (e if np.isfinite(e) else big), g

    class Budget(Exception):
        pass

    def stop(xk):
        if c.elapsed() > budget or (c.history and c.history[-1][1] <= atol):
            raise Budget

    x0 = model.u.x.array.copy()
    best = {"x": x0}

    def tracked(x):
        best["x"] = x.copy()
        return fun(x)

    try:
        res = minimize(tracked, x0, jac=True, method="L-BFGS-B", callback=stop,
                       options={"maxiter": 10**7, "maxfun": 10**8, "gtol": 0.0, "ftol": 0.0,
                                "maxcor": 20})
        x = res.x
    except Budget:
        x = best["x"]
    return _summary(c, x, atol)


def _mass(model: PackingModel) -> np.ndarray:
    m = model.solver._mass.array.copy()
    m[m == 0] = 1.0
    return m


def _summary(c: Counted, x: np.ndarray, atol: float, extra: dict | None = None) -> dict:
    e = c.energy(x)
    g = np.linalg.norm(c.gradient(x))
    reached = next((t for t, r in c.history if r <= atol), None)
    out = {"wall_s": c.elapsed(), "time_to_tol_s": reached, "residual": g, "energy": e,
           "energy_evals": c.n_energy, "gradient_evals": c.n_gradient,
           "history": c.history}
    out.update(extra or {})
    return out


METHODS = {"newton": run_newton, "gd": run_gd, "fire": run_fire, "lbfgs": run_lbfgs}


def starts(model: PackingModel):
    """(name, function putting the model at that start) for the two cases."""
    u0, box0 = model.get_state()

    def compression():
        model.set_state(u0, box0)
        s = math.exp(-DELTA)
        model.deform_affine([s, s])

    def shear():
        model.set_state(u0, box0)
        PackingStrain(model).strain(EPS)

    return [("compression step δ = 0.01", compression), ("shear step ε = 1e-4", shear)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--budget", type=float, default=120.0, help="wall seconds per method")
    p.add_argument("--out", type=Path, default=Path("benchmarks/output/solvers"))
    a = p.parse_args(argv)
    if MPI.COMM_WORLD.size != 1:
        raise SystemExit("benchmarks/solvers.py runs serially (scipy and FIRE act on all dofs)")
    a.out.mkdir(parents=True, exist_ok=True)
    state = a.out / "state"
    control = CompressionControl(target_pressure=PRESSURE, shear_eps=None)
    resume = (state / "checkpoint.npz").exists()
    compress(CONFIG, control, state, resume=resume, comm=MPI.COMM_SELF, progress=False)
    model = PackingModel.from_run(state, comm=MPI.COMM_SELF)
    results = {}
    for case, put in starts(model):
        results[case] = {}
        for name, method in METHODS.items():
            put()
            print(f"{case}: {name} ...", flush=True)
            results[case][name] = method(model, a.budget)
            r = results[case][name]
            print(f"  residual {r['residual']:.3g} in {r['wall_s']:.1f} s, "
                  f"{r['energy_evals']} E / {r['gradient_evals']} ∇E", flush=True)
    (a.out / "solvers.json").write_text(json.dumps(results, indent=1, default=float))
    write_report(results, a.out, a.budget)
    return 0


def _time_to(history, level: float):
    return next((t for t, r in history if r <= level), None)


def write_report(results: dict, out: Path, budget: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    atol = CONFIG.atol
    levels = [1e-3, 1e-5, 1e-7, atol]
    head = " | ".join(f"t(‖∇E‖ ≤ {v:g}) s" for v in levels)
    lines = [f"Start: equilibrium of N = 16, NΩ = 1/133, seed 1 at Π ≈ {PRESSURE} NkT; "
             f"budget {budget:g} s per method; machine {platform.node()}. Times are wall "
             "seconds until the residual first drops below each level ('—': not within the "
             "budget); the ratio column is the time to the last level reached by the method "
             "over Newton's time to the same level.", "",
             f"| start | method | {head} | ‖∇E‖ reached | energy evals | gradient evals "
             "| E − E_newton | ratio to newton |",
             "|---|---|" + "---|" * len(levels) + "---|---|---|---|---|"]
    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 3.8))
    for ax, (case, by_method) in zip(np.atleast_1d(axes), results.items(), strict=True):
        ref = by_method["newton"]
        t_ref = [_time_to(ref["history"], v) for v in levels]
        for name, r in by_method.items():
            times = [_time_to(r["history"], v) for v in levels]
            cells = " | ".join("—" if t is None else f"{t:.3g}" for t in times)
            last = max((i for i, t in enumerate(times) if t is not None), default=None)
            ratio = ("—" if last is None or t_ref[last] is None
                     else f"{times[last] / max(t_ref[last], 1e-9):.3g} (at {levels[last]:g})")
            lines.append(
                f"| {case} | {name} | {cells} | {r['residual']:.2e} | {r['energy_evals']} | "
                f"{r['gradient_evals']} | {r['energy'] - ref['energy']:.2e} | {ratio} |")
            h = np.array(r["history"])
            if h.size:
                ax.loglog(np.maximum(h[:, 0], 1e-3), h[:, 1], label=name)
        ax.axhline(atol, color="k", lw=0.6, ls=":")
        ax.set_title(case, fontsize=9)
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel("‖∇E‖₂")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "solvers.png", dpi=110)
    (out / "solvers.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
