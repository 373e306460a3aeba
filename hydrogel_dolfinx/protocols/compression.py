"""Quasi-static protocols: compression of a packing from free swelling to a target Π or φ.

Up to jamming the particles carry no load and keep their free-swollen circular shape, so that
stage is solved as rigid disks (:mod:`hydrogel_dolfinx.jamming`); the FE compression starts
from the jammed disks, just past jamming. Each FE step maps every node and the cell
affinely, ``x → s x`` with ``s = e^{−δ}``, and
re-equilibrates. The step ``δ`` (in ln L) adapts: halved when SNES fails or a state is outside
the domain (the last accepted state is restored), grown ×1.5 after an easy step, and capped
so that Π does not jump by more than ``max_pressure_step`` (extrapolated from the last two
states) and the target is not overshot. Every accepted state is an equilibrium (SNES reason
> 0 at the configured ``atol``) whose Hessian has no negative eigenvalue beyond the rigid
modes; a saddle is perturbed (seeded) and relaxed again. Where even tiny steps fail, the
branch of equilibria has ended (a fold: the packing must rearrange); one relaxation with a
ten-fold iteration budget then follows the event to the next minimum, and the row is marked
``rearrangement = 1``. The first FE state (every contact of the jammed disks forms at once)
gets the same larger budget if the ordinary relaxation does not reach a minimum.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from hydrogel_dolfinx.analysis.fields import local_fields
from hydrogel_dolfinx.analysis.shear import PackingStrain, shear_modulus_linear, shear_modulus_step
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.jamming import jam_disks
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.solver.minimiser import DomainError
from hydrogel_dolfinx.storage.paraview import FieldWriter
from hydrogel_dolfinx.storage.rundir import RunDirectory

__all__ = ["CompressionControl", "compress", "snapshot_name", "snapshots_at"]


# a step that still fails at or below this many min_step is taken as the end of a branch of
# equilibria: one relaxation with this iteration budget then carries the packing through the
# rearrangement (module constants, not run parameters: runs saved before them still resume)
REARRANGEMENT_STEPS = 4
REARRANGEMENT_ITERATIONS = 400


@dataclass(frozen=True)
class CompressionControl:
    target_pressure: float | None = 4.0
    target_phi: float | None = None
    step: float = 0.01  # initial δ = −Δ ln L
    min_step: float = 1e-4
    max_step: float = 0.05
    max_pressure_step: float = 0.5  # NkT per step, above jamming
    easy_iterations: int = 8
    max_steps: int = 2000
    saddle_retries: int = 3
    jamming_overlap: float = 1e-2  # mean disk overlap (of σ) where the FE stage starts
    shear_eps: float | None = 1e-4  # strain of the μ step (None: no shear modulus)
    shear_min_pressure: float = 0.01  # μ is measured at states above this Π (jammed)

    def __post_init__(self):
        if self.target_pressure is None and self.target_phi is None:
            raise ValueError("give target_pressure or target_phi")
        if self.target_pressure is not None and not self.target_pressure > 0:
            raise ValueError(f"target_pressure must be > 0, got {self.target_pressure}")
        if not 0 < self.min_step <= self.step <= self.max_step:
            raise ValueError(
                f"steps must satisfy 0 < min_step <= step <= max_step, got "
                f"{self.min_step}, {self.step}, {self.max_step}"
            )


def _reached(row: dict, control: CompressionControl) -> bool:
    if control.target_pressure is not None and row["pressure"] >= control.target_pressure:
        return True
    return control.target_phi is not None and row["phi"] >= control.target_phi


def _validate_target(config: PackingConfig, control: CompressionControl) -> None:
    if control.target_phi is not None and not 0 < control.target_phi < config.j0:
        raise ValueError(
            f"target_phi must lie in (0, J0) = (0, {config.j0:.6g}) for n_omega = "
            f"{config.n_omega:g}: φ ≥ J0 would compress the gel below its dry volume"
        )


def _escape_saddle(model: PackingModel) -> None:
    """Step along the lowest Hessian eigenmode, to the side of lower energy; the largest nodal
    move is a tenth of the contact range (enough to leave the saddle, not to jump a facet),
    halved while both sides leave the domain (J ≤ 1 or interpenetration)."""
    _, mode = model.solver.lowest_mode()
    amp = model.comm.allreduce(float(np.abs(mode.array).max(initial=0.0)), MPI.MAX)
    direction = mode.array / max(amp, 1e-300)
    u0 = model.u.x.array.copy()
    n_own = direction.size
    for halvings in range(8):
        step = direction * 0.1 * model.law.R * 0.5**halvings
        trials = []
        for sign in (1.0, -1.0):
            trial = u0.copy()
            trial[:n_own] += sign * step
            model.set_state(trial, model.box)
            trials.append((model.solver.energy(), sign))
        energy, sign = min(trials)
        if np.isfinite(energy):
            trial = u0.copy()
            trial[:n_own] += sign * step
            model.set_state(trial, model.box)
            return
    model.set_state(u0, model.box)  # no admissible move: stay (the caller cuts the step)


def _long_relax(model: PackingModel, retries: int):
    """:func:`_relax` with ``REARRANGEMENT_ITERATIONS`` Newton iterations per solve."""
    budget, model.solver.max_it = model.solver.max_it, REARRANGEMENT_ITERATIONS
    try:
        return _relax(model, retries)
    finally:
        model.solver.max_it = budget


def _relax(model: PackingModel, retries: int):
    """Equilibrate to a local minimum. A converged saddle is left along the lowest eigenmode
    and relaxed again (up to ``retries`` times). A solve that stalled on negative curvature
    (the modified Newton step barely moves along an unstable direction whose gradient is
    tiny) gets one such escape: if that fails too, the state is unstable under this step
    (e.g. a surface about to crease) and the caller cuts the step back."""
    iterations = 0
    stalled = 0
    for attempt in range(retries + 1):
        result = model.equilibrate()
        iterations += result.iterations
        negative = model.negative_eigenvalues() if result.converged else -1
        if result.converged and negative == 0:
            break
        if not result.converged:
            stalled += 1
            if result.negative_curvature == 0 or stalled > 1:
                break
        if attempt < retries:
            _escape_saddle(model)
    return result, negative, iterations


def compress(
    config: PackingConfig,
    control: CompressionControl,
    out,
    *,
    resume: bool = False,
    comm: MPI.Comm = MPI.COMM_WORLD,
    progress: bool = True,
    log=None,
    snapshots=(),
    fields: bool = False,
) -> list[dict]:
    """Run (or resume) a compression; returns the rows of ``compression.csv``.

    ``snapshots``: φ values; the first accepted state at or past each is kept as
    ``snapshots/phi_<φ>.npz`` (outputs only: they do not enter the run's parameters).
    ``fields``: also write every accepted state, in the current configuration with the element
    pressure and particle index, to the ParaView series ``fields/states_<first row>.pvd``
    (time = row number; a resumed run starts a new series at its first new row)."""
    _validate_target(config, control)
    # every rank must take the same branch (a rank testing the folder itself could see the
    # run.json that rank 0 has just written, and wait for a checkpoint that never comes)
    resume = comm.bcast(bool(resume), root=0)
    params = {"config": config.as_dict(), "control": control.__dict__.copy()}
    run = RunDirectory(out, table="compression", parameters=params, resume=resume, comm=comm)
    t_start = time.perf_counter()
    model = PackingModel(config, comm)
    rows: list[dict] = []
    delta = control.step
    saved = run.load() if resume else None
    if saved is not None:
        X, u, box, rows, ctrl = saved
        model.scatter_state(X, u, box)
        delta = ctrl["delta"]
    run.update_json(mesh=model.statistics(), status="running")
    writer = None
    if fields:
        writer = FieldWriter(run.path / "fields" / f"states_{len(rows):05d}.pvd", model)
    saved_names = run.snapshot_names()
    # on resume, values already passed without a snapshot stay without one
    passed = rows[-1]["phi"] if rows else -np.inf
    pending = sorted(float(p) for p in snapshots
                     if snapshot_name(p) not in saved_names and float(p) > passed)
    say = log if (log is not None and comm.rank == 0) else (lambda *_: None)

    bar = None
    if progress and comm.rank == 0:
        from tqdm import tqdm

        total = control.target_pressure if control.target_pressure else control.target_phi
        unit = "NkT" if control.target_pressure else "φ"
        # Π and φ grow unevenly (nothing happens until jamming), so no time estimate
        bar = tqdm(total=total, unit=unit, desc="compress", leave=True, dynamic_ncols=True,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total:.3g} "
                              "{unit} [{elapsed}] {postfix}")

    def advance_bar(row):
        if bar is not None:
            value = row["pressure"] if control.target_pressure else row["phi"]
            bar.n = min(max(value, 0.0), bar.total)
            bar.set_postfix(phi=f"{row['phi']:.3f}", step=row["step"])
            bar.refresh()

    def accept(result, negative, iterations, wall, next_delta, step_used, rearranged=False):
        row = {"step": len(rows)}
        row.update(model.measure())
        row.update(
            snes_iterations=iterations,
            snes_reason=result.reason,
            residual_norm=result.residual_norm,
            negative_eigenvalues=negative,
            step_delta=step_used,
            rearrangement=int(rearranged),
            wall_s=wall,
        )
        row.update(_shear_columns(model, row, control))
        rows.append(row)
        X, u = model.gather_state()
        # the checkpoint holds the controller as the next step will use it
        run.save(X, u, model.box, rows, {"delta": next_delta})
        if writer is not None:
            writer.write(row["step"], local_fields(model))
        for phi in pending:
            if row["phi"] >= phi:
                run.save_snapshot(snapshot_name(phi), X, u, model.box, row)
        pending[:] = [p for p in pending if row["phi"] < p]
        advance_bar(row)
        say(_format_row(row))
        return row

    if not rows:
        t0 = time.perf_counter()
        jam = jam_disks(model.packing.centers, model.contact_disk_radii(), model.box,
                        overlap=control.jamming_overlap)
        model.place_free_swollen(jam.centers, jam.box)
        run.update_json(jamming={k: v for k, v in jam.__dict__.items()
                                 if k not in ("centers", "box")} | {"box": jam.box.tolist()})
        say(f"rigid-disk stage: jammed at box {jam.box[0]:.4f} ({jam.steps} relaxations, "
            f"{jam.n_contacts} contacts, mean overlap {jam.mean_overlap:.3g})")
        u_start, box_start = model.get_state()
        result, negative, iterations = _relax(model, control.saddle_retries)
        if not (result.converged and negative == 0):
            # the disks at jamming are a far start (every contact forms at once, particles
            # rearrange): as after a fold, one relaxation with the larger budget
            say(f"  first state: relaxing up to {REARRANGEMENT_ITERATIONS} iterations")
            model.set_state(u_start, box_start)
            result, negative, more = _long_relax(model, control.saddle_retries)
            iterations += more
        if not (result.converged and negative == 0):
            run.update_json(status="failed: first state past jamming did not converge",
                            wall_s=time.perf_counter() - t_start)
            raise RuntimeError(f"first state past jamming did not converge: {result}")
        accept(result, negative, iterations, time.perf_counter() - t0, delta, 0.0)
    else:
        advance_bar(rows[-1])

    status = "completed"
    long_tried = False  # one long relaxation per accepted state
    while not _reached(rows[-1], control):
        if len(rows) > control.max_steps:
            status = "stopped: max_steps"
            break
        # the cap (pressure rise, target) shortens this step only, not the controller's δ
        step = min(delta, _pressure_cap(rows, control), control.max_step)
        u_prev, box_prev = model.get_state()
        t0 = time.perf_counter()
        s = math.exp(-step)
        model.deform_affine([s, s])
        try:
            result, negative, iterations = _relax(model, control.saddle_retries)
            ok = result.converged and negative == 0
        except DomainError:
            ok, result = False, None
        rearranged = False
        if not ok and step <= REARRANGEMENT_STEPS * control.min_step and not long_tried:
            long_tried = True
            # even tiny steps fail: the branch of equilibria ends here (a fold), and the
            # packing must rearrange — relax through the event with a larger budget
            say(f"  rearrangement at δ = {step:.3g}: relaxing up to "
                f"{REARRANGEMENT_ITERATIONS} iterations")
            model.set_state(u_prev, box_prev)
            model.deform_affine([s, s])
            try:
                result, negative, more = _long_relax(model, control.saddle_retries)
                iterations += more
                ok = rearranged = result.converged and negative == 0
            except DomainError:
                ok, result = False, None
        if not ok:
            model.set_state(u_prev, box_prev)
            delta = 0.5 * step
            say(f"  step rejected (reason {getattr(result, 'reason', 'domain')}); "
                f"δ → {delta:.3g}")
            if delta < control.min_step:
                status = "failed: step below min_step"
                break
            continue
        next_delta = control.step if rearranged else delta  # a new branch: start afresh
        if iterations <= control.easy_iterations:
            next_delta = min(1.5 * delta, control.max_step)
        accept(result, negative, iterations, time.perf_counter() - t0, next_delta, step,
               rearranged)
        delta = next_delta
        long_tried = False
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    run.update_json(status=status, wall_s=time.perf_counter() - t_start, n_rows=len(rows))
    if status != "completed":
        raise RuntimeError(f"compression {status} at φ = {rows[-1]['phi']:.4f}")
    return rows


def snapshot_name(phi: float) -> str:
    return f"phi_{phi:.3f}"


def _shear_columns(model: PackingModel, row: dict, control: CompressionControl) -> dict:
    """μ by both routes on a copy of the state (the state itself is left unchanged)."""
    nan = float("nan")
    if control.shear_eps is None or row["pressure"] < control.shear_min_pressure:
        return {"mu_step": nan, "mu_linear": nan, "shear_wall_s": 0.0,
                "shear_stress": 0.5 * (row["sigma_xx"] - row["sigma_yy"])}
    t0 = time.perf_counter()
    target = PackingStrain(model)
    # a failed measurement is a NaN in its column, never a number; the compression goes on
    shear_stress = 0.5 * (row["sigma_xx"] - row["sigma_yy"])
    try:
        mu_linear = shear_modulus_linear(target).mu
    except RuntimeError:  # the factorisation of H failed (FactorisationError)
        mu_linear = nan
    try:
        mu_step = shear_modulus_step(target, control.shear_eps).mu
    except RuntimeError:  # the sheared state did not converge (e.g. a rearrangement)
        mu_step = nan
    return {"mu_step": mu_step, "mu_linear": mu_linear, "shear_stress": shear_stress,
            "shear_wall_s": time.perf_counter() - t0}


def _pressure_cap(rows: list[dict], control: CompressionControl) -> float:
    """Largest δ keeping ΔΠ ≤ max_pressure_step and Π ≤ target, by linear extrapolation."""
    if len(rows) < 2:
        return control.max_step
    a, b = rows[-2], rows[-1]
    dlnL = math.log(a["box_length"] / b["box_length"])
    slope = (b["pressure"] - a["pressure"]) / dlnL if dlnL > 0 else 0.0
    if slope <= 1e-12:
        return control.max_step
    cap = control.max_pressure_step / slope
    if control.target_pressure is not None:
        remaining = control.target_pressure - b["pressure"]
        # aim slightly past the target so that the last step reaches it
        cap = min(cap, max(1.02 * remaining / slope, control.min_step))
    return max(cap, control.min_step)


def _format_row(row: dict) -> str:
    return (
        f"step {row['step']:4d}  φ = {row['phi']:.4f}  Π = {row['pressure']:.4f} "
        f"(monolith {row['pressure_monolith']:.4f})  contacts {row['n_contacts']:3d}  "
        f"μ {row['mu_step']:.4f}/{row['mu_linear']:.4f}  "
        f"SNES {row['snes_iterations']:3d}  neg {row['negative_eigenvalues']}  "
        f"{row['wall_s']:.2f} s"
    )


def snapshots_at(config: PackingConfig, phis, out, *, comm: MPI.Comm = MPI.COMM_WORLD,
                 **control) -> list:
    """Paths of the snapshots at each φ of ``phis`` of the run in ``out``: compressed (or
    resumed) to ``max(phis)`` if any is missing, reused as they are otherwise. ``control``:
    more :class:`CompressionControl` fields (e.g. ``max_step``, to land close to each φ)."""
    from pathlib import Path

    out = Path(out)
    paths = [out / "snapshots" / f"{snapshot_name(p)}.npz" for p in phis]
    if not comm.bcast(all(p.exists() for p in paths), root=0):
        ctrl = CompressionControl(target_pressure=None, target_phi=max(phis), shear_eps=None,
                                  **control)
        compress(config, ctrl, out, resume=comm.bcast((out / "run.json").exists(), root=0),
                 comm=comm, progress=False, snapshots=list(phis))
    return paths
