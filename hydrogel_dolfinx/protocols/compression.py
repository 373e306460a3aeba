"""Compression of a packing from free swelling to a target Π or φ, recorded state by state.

Up to jamming the particles carry no load and keep their free-swollen circular shape, so that
stage is solved as rigid disks (:mod:`hydrogel_dolfinx.jamming`); the FE compression starts
from the jammed disks, just past jamming. From there each step maps every node and the cell
affinely and re-equilibrates (:mod:`~.relaxation`), with the step δ chosen by
:class:`~.stepping.StepController`. Every accepted state is an equilibrium whose Hessian has
no negative eigenvalue beyond the rigid modes. Where even tiny steps fail, the branch of
equilibria has ended (a fold: the packing must rearrange): one long relaxation follows the
event to the next minimum, and the row is marked ``rearrangement = 1``. The first FE state
(every contact of the jammed disks forms at once) gets the same larger budget if the ordinary
relaxation does not reach a minimum.

:class:`Recorder` does everything that happens to an accepted state: its row (measurements,
μ, solver statistics) goes to ``compression.csv`` and the state to ``checkpoint.npz`` (both
atomic), snapshots past given φ, the ParaView series, the progress bar and the log.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from hydrogel_dolfinx.analysis.fields import local_fields
from hydrogel_dolfinx.analysis.shear import shear_columns
from hydrogel_dolfinx.config import PackingConfig
from hydrogel_dolfinx.jamming import jam_disks
from hydrogel_dolfinx.model import PackingModel
from hydrogel_dolfinx.parameters import ParameterError
from hydrogel_dolfinx.protocols.relaxation import long_relax, relax
from hydrogel_dolfinx.protocols.stepping import CompressionControl, StepController, reached
from hydrogel_dolfinx.protocols.tangent import compression_tangent, predicted_start
from hydrogel_dolfinx.solver.items import DomainError
from hydrogel_dolfinx.storage.paraview import FieldWriter
from hydrogel_dolfinx.storage.rundir import RunDirectory

__all__ = ["CompressionControl", "CompressionStopped", "Recorder", "compress", "snapshot_name",
           "snapshots_at"]


class CompressionStopped(RuntimeError):
    """A run that ended short of its target, with the reason recorded in its run.json (the
    branch of equilibria ended, or max_steps): a result, not a crash."""


def snapshot_name(phi: float) -> str:
    return f"phi_{phi:.3f}"


def run_and_state(source, phi: float) -> tuple[Path, Path]:
    """(run folder, state file) that ``source`` names: a state ``.npz`` (a snapshot or a
    checkpoint) as it is, a run folder (or its ``snapshots`` folder) through its snapshot
    at ``phi``."""
    source = Path(source)
    if source.suffix == ".npz":
        return (source.parents[1] if source.parent.name == "snapshots" else source.parent,
                source)
    run = source.parent if source.name == "snapshots" else source
    return run, run / "snapshots" / f"{snapshot_name(phi)}.npz"


def state_at(phi: float, source=None, *, config: PackingConfig, out,
             comm: MPI.Comm = MPI.COMM_WORLD, **control) -> tuple[Path, Path]:
    """(run folder, state file) of the first state at or past ``phi``: the one ``source``
    names (:func:`run_and_state`) if given, otherwise the snapshot of ``config``'s run in
    ``out``, compressed there first if it is missing (:func:`snapshots_at`)."""
    if source is not None:
        return run_and_state(source, phi)
    (state,) = snapshots_at(config, [phi], out, comm=comm, **control)
    return Path(out), state


def _validate_target(config: PackingConfig, control: CompressionControl) -> None:
    if control.target_phi is not None and not 0 < control.target_phi < config.j0:
        raise ParameterError(
            "target_phi", f"target_phi must lie in (0, J0) = (0, {config.j0:.6g}) for "
            f"n_omega = {config.n_omega:g}: φ ≥ J0 would compress the gel below its dry volume")


class Recorder:
    """Writes every accepted state (module docstring); ``rows`` is the table so far."""

    def __init__(self, run: RunDirectory, model: PackingModel, control: CompressionControl,
                 rows: list[dict], *, snapshots=(), fields: bool = False,
                 progress: bool = True, log=None, started: float | None = None):
        self.run, self.model, self.control, self.rows = run, model, control, rows
        self.started = time.perf_counter() if started is None else started
        comm = model.comm
        self.say = log if (log is not None and comm.rank == 0) else (lambda *_: None)
        self.writer = None
        if fields:
            self.writer = FieldWriter(run.path / "fields" / f"states_{len(rows):05d}.pvd", model)
        saved = run.snapshot_names()
        # on resume, values already passed without a snapshot stay without one
        passed = rows[-1]["phi"] if rows else -np.inf
        self.pending = sorted(float(p) for p in snapshots
                              if snapshot_name(p) not in saved and float(p) > passed)
        self.bar = self._progress_bar() if progress and comm.rank == 0 else None
        self.tangent = None  # the predictor of the last accepted state
        if rows:
            self._advance(rows[-1])
            # a resumed run: the candidate lists and the predictor as the uninterrupted run
            # made them at this state (see accept)
            model.contact.rebuild_candidates()
            if control.predictor == "tangent":
                self.tangent = compression_tangent(model)

    def _progress_bar(self):
        from tqdm import tqdm

        c = self.control
        total = c.target_pressure if c.target_pressure else c.target_phi
        unit = "NkT" if c.target_pressure else "φ"
        # Π and φ grow unevenly (nothing happens until jamming), so no time estimate
        return tqdm(total=total, unit=unit, desc="compress", leave=True, dynamic_ncols=True,
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total:.3g} "
                               "{unit} [{elapsed}] {postfix}")

    def _advance(self, row: dict) -> None:
        if self.bar is not None:
            value = row["pressure"] if self.control.target_pressure else row["phi"]
            self.bar.n = min(max(value, 0.0), self.bar.total)
            self.bar.set_postfix(phi=f"{row['phi']:.3f}", step=row["step"])
            self.bar.refresh()

    def accept(self, result, negative: int, iterations: int, wall: float, next_delta: float,
               step_used: float, rearranged: bool = False) -> dict:
        """Measure, record and report the current (accepted) state; returns its row."""
        model, rows = self.model, self.rows
        # contact candidates built at every accepted state, as a run resumed from it builds
        # them: kept lists would carry the path's history into the round-off (pair order,
        # sparsity pattern, MUMPS ordering), and a resumed run would drift from it in the
        # last bits
        model.contact.rebuild_candidates()
        row = {"step": len(rows)}
        row.update(model.observables())
        row.update(snes_iterations=iterations, snes_reason=result.reason,
                   residual_norm=result.residual_norm, negative_eigenvalues=negative,
                   step_delta=step_used, rearrangement=int(rearranged), wall_s=wall)
        # the tangent before μ's strain step: both reuse the state's factorised Hessian
        self.tangent = (compression_tangent(model) if self.control.predictor == "tangent"
                        else None)
        row.update(self._shear(row))
        model.contact.rebuild_candidates()  # the strain step of μ may have moved the lists
        rows.append(row)
        X, u = model.gather_state()
        # the checkpoint holds the controller as the next step will use it
        self.run.save(X, u, model.box, rows, {"delta": next_delta})
        self.run.record_wall(time.perf_counter() - self.started)
        if self.writer is not None:
            self.writer.write(row["step"], local_fields(model))
        for phi in [p for p in self.pending if row["phi"] >= p]:
            self.run.save_snapshot(snapshot_name(phi), X, u, model.box, row)
        self.pending = [p for p in self.pending if row["phi"] < p]
        self._advance(row)
        self.say(_format_row(row))
        return row

    def reject(self, reason, iterations: int, next_delta: float) -> None:
        """Count a rejected step in run.json and log it: its iterations are spent, but belong
        to no row."""
        self.run.add_to_json(rejected_steps=1, rejected_iterations=iterations)
        self.say(f"  step rejected (reason {reason}, {iterations} Newton iterations); "
                 f"δ → {next_delta:.3g}")

    def _shear(self, row: dict) -> dict:
        c = self.control
        measure = c.shear_eps is not None and row["pressure"] >= c.shear_min_pressure
        return shear_columns(self.model, c.shear_eps if measure else None,
                             0.5 * (row["sigma_xx"] - row["sigma_yy"]))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.writer is not None:
            self.writer.close()


def _format_row(row: dict) -> str:
    return (
        f"step {row['step']:4d}  φ = {row['phi']:.4f}  Π = {row['pressure']:.4f} "
        f"(monolith {row['pressure_monolith']:.4f})  contacts {row['n_contacts']:3d}  "
        f"μ {row['mu_step']:.4f}/{row['mu_linear']:.4f}  "
        f"SNES {row['snes_iterations']:3d}  neg {row['negative_eigenvalues']}  "
        f"{row['wall_s']:.2f} s"
    )


def _minimum(model, control, long: bool):
    """(ok, result, negative, iterations) of a relaxation; a start outside the model is a
    failure, not an error."""
    try:
        if long:
            result, negative, its = long_relax(model, control.saddle_retries,
                                               control.rearrangement_iterations)
        else:
            result, negative, its = relax(model, control.saddle_retries)
    except DomainError:
        return False, None, -1, 0
    return bool(result.converged and negative == 0), result, negative, its


def _first_state(model, control, run, recorder, delta: float) -> None:
    t0 = time.perf_counter()
    jam = jam_disks(model.packing.centers, model.contact_disk_radii(), model.box,
                    overlap=model.jamming_overlap(control.jamming_overlap))
    model.place_free_swollen(jam.centers, jam.box)
    if not model.contact.admissible():  # the disks overlapped by more than the contact range
        raise ParameterError(
            "jamming_overlap", f"the jammed disks (mean overlap {jam.mean_overlap:.3g} of σ) "
            "leave the particles overlapping: lower jamming_overlap")
    run.update_json(jamming={k: v for k, v in jam.__dict__.items()
                             if k not in ("centers", "box")} | {"box": jam.box.tolist()})
    recorder.say(f"rigid-disk stage: jammed at box {jam.box[0]:.4f} ({jam.steps} relaxations, "
                 f"{jam.n_contacts} contacts, mean overlap {jam.mean_overlap:.3g})")
    u_start, box_start = model.get_state()
    ok, result, negative, iterations = _minimum(model, control, long=False)
    if not ok:
        # the disks at jamming are a far start (every contact forms at once, particles
        # rearrange): as after a fold, one relaxation with the larger budget
        recorder.say(f"  first state: relaxing up to {control.rearrangement_iterations} "
                     "iterations")
        model.set_state(u_start, box_start)
        ok, result, negative, more = _minimum(model, control, long=True)
        iterations += more
    if not ok:
        raise CompressionStopped(f"first state past jamming did not converge: {result}")
    recorder.accept(result, negative, iterations, time.perf_counter() - t0, delta, 0.0)


def _compression_step(model, controller: StepController, recorder: Recorder,
                      long_tried: bool) -> tuple[str, bool]:
    """One step from the last accepted state: ``("accepted" | "rejected" | "failed",
    long relaxation tried)``."""
    control, rows = controller.control, recorder.rows
    step = controller.propose(rows)
    u_prev, box_prev = model.get_state()
    t0 = time.perf_counter()
    s = math.exp(-step)
    model.deform_affine([s, s])
    predicted_start(model, step, recorder.tangent)
    ok, result, negative, iterations = _minimum(model, control, long=False)
    rearranged = False
    if not ok and controller.at_branch_end(step) and not long_tried:
        long_tried = True
        # even tiny steps fail: the branch of equilibria ends here (a fold), and the packing
        # must rearrange — relax through the event with a larger budget
        recorder.say(f"  rearrangement at δ = {step:.3g}: relaxing up to "
                     f"{control.rearrangement_iterations} iterations")
        model.set_state(u_prev, box_prev)
        model.deform_affine([s, s])
        predicted_start(model, step, recorder.tangent)
        ok, result, negative, more = _minimum(model, control, long=True)
        iterations += more
        rearranged = ok
    if not ok:
        model.set_state(u_prev, box_prev)
        alive = controller.reject(step)
        recorder.reject(getattr(result, "reason", "domain"), iterations, controller.delta)
        return ("rejected" if alive else "failed"), long_tried
    next_delta = controller.accept(iterations, rearranged)
    recorder.accept(result, negative, iterations, time.perf_counter() - t0, next_delta, step,
                    rearranged)
    return "accepted", False


def compress(config: PackingConfig, control: CompressionControl, out, *, resume: bool = False,
             comm: MPI.Comm = MPI.COMM_WORLD, progress: bool = True, log=None, snapshots=(),
             fields: bool = False, from_snapshot: str | None = None) -> list[dict]:
    """Run (or resume, or extend to a new target) a compression; returns the rows of
    ``compression.csv``.

    ``snapshots``: φ values; the first accepted state at or past each is kept as
    ``snapshots/phi_<φ>.npz`` (outputs only: they do not enter the run's parameters).
    ``fields``: also write every accepted state, in the current configuration with the element
    pressure and particle index, to the ParaView series ``fields/states_<first row>.pvd``
    (time = row number; a resumed run starts a new series at its first new row).
    ``from_snapshot``: resume from ``snapshots/<name>.npz`` instead of the checkpoint (after
    a damaged checkpoint; the rows after the snapshot's are dropped)."""
    _validate_target(config, control)
    if from_snapshot is not None and not resume:
        raise ValueError("--from-snapshot continues a saved run: pass --resume too")
    # every rank must take the same branch (a rank testing the folder itself could see the
    # run.json that rank 0 has just written, and wait for a checkpoint that never comes)
    resume = comm.bcast(bool(resume), root=0)
    run = RunDirectory(out, table="compression", config=config, control=control,
                       resume=resume, comm=comm)
    t_start = time.perf_counter()
    model = PackingModel(config, comm)
    rows: list[dict] = []
    controller = StepController(control, control.step)
    if from_snapshot is not None:
        saved = run.load_snapshot(from_snapshot, {"delta": control.step})
    else:
        saved = run.load() if resume else None
    if saved is not None:
        X, u, box, rows, state = saved
        model.scatter_state(X, u, box)
        controller.delta = state["delta"]
    run.update_json(mesh=model.statistics(), status="running")
    recorder = Recorder(run, model, control, rows, snapshots=snapshots, fields=fields,
                        progress=progress, log=log, started=t_start)
    status = "completed"
    try:
        if not rows:
            try:
                _first_state(model, control, run, recorder, controller.delta)
            except RuntimeError:
                run.end_invocation(time.perf_counter() - t_start)
                run.update_json(status="failed: first state past jamming did not converge")
                raise
        long_tried = False  # one long relaxation per accepted state
        while not reached(rows[-1], control):
            if len(rows) > control.max_steps:
                status = "stopped: max_steps"
                break
            outcome, long_tried = _compression_step(model, controller, recorder, long_tried)
            if outcome == "failed":
                status = "failed: step below min_step"
                break
    finally:
        recorder.close()
        model.close(release=sys.exc_info()[0] is None)  # no collective after an exception
    # wall_s: the total of the invocations (resumed and extended ones added; one that was
    # killed counts to its last accepted state, see RunDirectory.record_wall)
    run.end_invocation(time.perf_counter() - t_start)
    run.update_json(status=status, n_rows=len(rows))
    if status != "completed":
        raise CompressionStopped(f"compression {status} at φ = {rows[-1]['phi']:.4f}, "
                                 f"Π = {rows[-1]['pressure']:.4g} NkT")
    return rows


def snapshots_at(config: PackingConfig, phis, out, *, comm: MPI.Comm = MPI.COMM_WORLD,
                 **control) -> list[Path]:
    """Paths of the snapshots at each φ of ``phis`` of the run in ``out``: compressed (or
    resumed) to ``max(phis)`` if any is missing, reused as they are otherwise. ``control``:
    more :class:`CompressionControl` fields (e.g. ``max_step``, to land close to each φ)."""
    out = Path(out)
    paths = [out / "snapshots" / f"{snapshot_name(p)}.npz" for p in phis]
    if not comm.bcast(all(p.exists() for p in paths), root=0):
        ctrl = CompressionControl(target_pressure=None, target_phi=max(phis), shear_eps=None,
                                  **control)
        compress(config, ctrl, out, resume=comm.bcast((out / "run.json").exists(), root=0),
                 comm=comm, progress=False, snapshots=list(phis))
    return paths
