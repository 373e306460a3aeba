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

    python benchmarks/solvers.py [--budget 180] [--report-only]

Raw results: ``benchmarks/data/solvers.json`` (per start and method: the time to each residual
level, evaluations, final residual, E − E_newton, and the residual history that the figure
draws; a data set without histories has its table and no figure).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import harness
import numpy as np

if TYPE_CHECKING:
    from hydrogel_dolfinx.model import PackingModel

NAME = "solvers"
OUT = harness.OUTPUT / NAME
PRESSURE = 4.0
DELTA = 0.01
EPS = 1e-4
ATOL = 1e-9  # PackingConfig's atol, the level every method aims at
LEVELS = (1e-3, 1e-5, 1e-7, ATOL)


def config():
    from hydrogel_dolfinx.config import PackingConfig

    return PackingConfig(n=4, seed=1, n_omega=1 / 133, surface_spacing=0.1)  # coarse, R = 6h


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
    x, _ = gradient_descent(c, model.u.x.array.copy(), model.solver.atol, budget)
    return _summary(c, x, model.solver.atol)


def gradient_descent(c: Counted, x: np.ndarray, atol: float, budget: float,
                     on_level: Callable | None = None, levels: Sequence[float] = ()
                     ) -> tuple[np.ndarray, str]:
    """Mass-preconditioned gradient descent with Armijo backtracking from ``x`` until
    ‖∇E‖ ≤ atol or ``budget`` wall seconds; ``on_level(level, x)`` is called the first time
    the residual drops below each of ``levels``. Returns the last iterate and why it stopped
    (``converged``, ``budget``, or ``line search``: no step down to 1e-14 decreased E)."""
    m = _mass(c.model)
    pending = sorted(levels, reverse=True)
    e, g = c.energy(x), c.gradient(x)
    eta = 1e-3
    while True:
        r = np.linalg.norm(g)
        while pending and r <= pending[0]:
            on_level(pending.pop(0), x)
        if r <= atol:
            return x, "converged"
        if c.elapsed() >= budget:
            return x, "budget"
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
            return x, "line search"
        x, e = trial, et
        g = c.gradient(x)
        eta *= 1.5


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


def _mass(model) -> np.ndarray:
    m = model.solver.mass.array.copy()
    m[m == 0] = 1.0
    return m


def _summary(c: Counted, x: np.ndarray, atol: float, extra: dict | None = None) -> dict:
    e = c.energy(x)
    g = np.linalg.norm(c.gradient(x))
    out = {"wall_s": c.elapsed(), "residual": g, "energy": e,
           "energy_evals": c.n_energy, "gradient_evals": c.n_gradient,
           "time_to": {f"{v:g}": _time_to(c.history, v) for v in LEVELS},
           "history": _thin(c.history)}
    out.update(extra or {})
    return out


def _thin(history, step: float = 0.03) -> list:
    """The history for the log–log figure: a point per 3 % of wall time (thousands of
    evaluations would make the raw file anything but compact), and the last one."""
    kept = []
    for t, r in history:
        if not kept or t > kept[-1][0] * (1 + step):
            kept.append((t, r))
    if history and kept[-1] != history[-1]:
        kept.append(history[-1])
    return kept


def _time_to(history, level: float):
    return next((t for t, r in history if r <= level), None)


METHODS = {"newton": run_newton, "gd": run_gd, "fire": run_fire, "lbfgs": run_lbfgs}


def starts(model):
    """(name, function putting the model at that start) for the two cases."""
    from hydrogel_dolfinx.analysis.shear import PackingStrain

    u0, box0 = model.get_state()

    def compression():
        model.set_state(u0, box0)
        s = math.exp(-DELTA)
        model.deform_affine([s, s])

    def shear():
        model.set_state(u0, box0)
        PackingStrain(model).strain(EPS)

    return [("compression step δ = 0.01", compression), ("shear step ε = 1e-4", shear)]


def run(args) -> None:
    from mpi4py import MPI

    from hydrogel_dolfinx.model import PackingModel
    from hydrogel_dolfinx.protocols.compression import CompressionControl, compress

    if MPI.COMM_WORLD.size != 1:
        raise harness.HarnessError("benchmarks/solvers.py runs serially (scipy and FIRE act "
                                   "on all dofs)")
    state = harness.output_dir(NAME) / "state"
    control = CompressionControl(target_pressure=PRESSURE, shear_eps=None)
    compress(config(), control, state, resume=(state / "checkpoint.npz").exists(),
             comm=MPI.COMM_SELF, progress=False)
    model = PackingModel.from_run(state, comm=MPI.COMM_SELF)
    results = {}
    for case, put in starts(model):
        results[case] = {}
        for name, method in METHODS.items():
            put()
            print(f"{case}: {name} ...", flush=True)
            r = results[case][name] = method(model, args.budget)
            print(f"  residual {r['residual']:.3g} in {r['wall_s']:.1f} s, "
                  f"{r['energy_evals']} E / {r['gradient_evals']} ∇E", flush=True)
        newton = results[case]["newton"]["energy"]
        for r in results[case].values():
            r["energy_minus_newton"] = r.pop("energy") - newton
    harness.write_data(NAME, {"budget_s": args.budget, "pressure": PRESSURE,
                              "levels": list(LEVELS), "results": results})


def report(args) -> list:
    data = harness.read_data(NAME)
    levels, results = data["levels"], data["results"]
    header = ["start", "method", *(f"t(‖∇E‖ ≤ {v:g}) s" for v in levels), "‖∇E‖ reached",
              "energy evals", "gradient evals", "E − E_newton", "ratio to newton"]
    rows = []
    for case, by_method in results.items():
        t_ref = [by_method["newton"]["time_to"][f"{v:g}"] for v in levels]
        for name, r in by_method.items():
            times = [r["time_to"][f"{v:g}"] for v in levels]
            last = max((i for i, t in enumerate(times) if t is not None), default=None)
            ratio = ("—" if last is None or t_ref[last] is None
                     else f"{times[last] / max(t_ref[last], 1e-9):.3g} (at {levels[last]:g})")
            rows.append([case, name, *("—" if t is None else f"{t:.3g}" for t in times),
                         f"{r['residual']:.2e}", r["energy_evals"], r["gradient_evals"],
                         f"{r['energy_minus_newton']:.2e}", ratio])
    lines = [f"Start: equilibrium of N = 16, NΩ = 1/133, seed 1 at Π ≈ {data['pressure']} NkT; "
             f"budget {data['budget_s']:g} s per method; machine {data['machine']['node']}. "
             "Times are wall seconds until the residual first drops below each level ('—': "
             "not within the budget); the ratio column is the time to the last level reached "
             "by the method over Newton's time to the same level.", "",
             *harness.table(header, rows)]
    paths = [harness.write_report(OUT / f"{NAME}.md", lines, args.force)]
    if all("history" in r for by_method in results.values() for r in by_method.values()):
        paths.append(figure(results, levels[-1]))
    return paths


def figure(results: dict, atol: float):
    """Residual against wall time, one panel per start."""
    fig = harness.figure(figsize=(5.5 * len(results), 3.8))
    for ax, (case, by_method) in zip(np.atleast_1d(fig.subplots(1, len(results))),
                                     results.items(), strict=True):
        for name, r in by_method.items():
            h = np.array(r["history"], dtype=float)
            if h.size:
                ax.loglog(np.maximum(h[:, 0], 1e-3), h[:, 1], label=name)
        ax.axhline(atol, color="k", lw=0.6, ls=":")
        ax.set_title(case, fontsize=9)
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel("‖∇E‖₂")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return harness.save_figure(fig, OUT / f"{NAME}.png")


def options(p) -> None:
    p.add_argument("--budget", type=float, default=180.0, help="wall seconds per method")


if __name__ == "__main__":
    raise SystemExit(harness.main(__doc__, run, report, options))
