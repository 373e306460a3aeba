"""Run directories: parameters, per-step table and checkpoints that survive interruption.

A run directory holds

* ``run.json``        schema version, parameters, software versions, mesh statistics, status;
* ``<table>.csv``     one row per accepted state (rewritten atomically from the checkpoint, so
                      a kill between two writes never leaves a row without its state);
* ``checkpoint.npz``  the latest accepted state (partition-independent: dry dof coordinates
                      and displacements, sorted), the cell, the step controller and all rows;
* ``snapshots/*.npz`` chosen earlier states (same content, one row).

Every write goes to a temporary file first and is renamed into place (atomic on POSIX), and
only rank 0 writes.

**Resuming.** The parameters of a saved run are read with the defaults of parameters it
predates filled in (``schema`` 1 files have no version). Parameters that change the states
already computed (mesh, material, contact, steps) must match; the others (targets,
``max_steps``, a preset name whose values are stored) may change, so a finished run can be
extended to a higher target. A damaged ``run.json`` or ``checkpoint.npz`` is reported as a
:class:`RunFileError` naming the file and what is still intact.
"""

from __future__ import annotations

import csv
import io as _io
import json
import os
import platform
import time
import zipfile
from pathlib import Path

import numpy as np
from mpi4py import MPI

from hydrogel_dolfinx.parameters import option, state_differences

__all__ = ["SCHEMA", "RunDirectory", "RunFileError", "atomic_write_bytes", "read_table",
           "software_versions"]

SCHEMA = 2


class RunFileError(RuntimeError):
    """A file of a run directory is missing or damaged; the message says what is intact."""


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def software_versions() -> dict[str, str]:
    import dolfinx
    import gmsh
    import scipy
    from petsc4py import PETSc

    from hydrogel_dolfinx import __version__

    return {
        "hydrogel_dolfinx": __version__,
        "dolfinx": dolfinx.__version__,
        "petsc": ".".join(str(v) for v in PETSc.Sys.getVersion()),
        "gmsh": gmsh.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "python": platform.python_version(),
        "mpi_size": str(MPI.COMM_WORLD.size),
    }


def _cell(text: str):
    """A CSV cell as written by :meth:`RunDirectory.write_table` (ints, exact floats)."""
    if text == "":
        return float("nan")
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text


def read_table(path: Path) -> list[dict]:
    """The rows of a run's CSV table with their numbers restored exactly."""
    with open(path) as f:
        return [{k: _cell(v) for k, v in row.items()} for row in csv.DictReader(f)]


class RunDirectory:
    """Output folder of one run; ``resume=True`` reopens it, otherwise it must be new/empty.

    ``config`` and ``control`` are the run's parameter dataclasses (with ``as_dict`` /
    ``__dict__`` and ``from_dict``); see the module docstring for what may change on resume.
    """

    def __init__(self, path, *, table: str, config, control, resume: bool = False,
                 comm: MPI.Comm = MPI.COMM_WORLD):
        self.path = Path(path)
        self.comm = comm
        self.table = self.path / f"{table}.csv"
        self.run_json = self.path / "run.json"
        self.checkpoint = self.path / "checkpoint.npz"
        error = None
        if comm.rank == 0:
            try:
                self._open(config, control, resume)
            except RunFileError as err:
                error = (RunFileError, str(err))
            except ValueError as err:
                error = (ValueError, str(err))
        error = comm.bcast(error, root=0)
        if error:
            raise error[0](error[1])

    @staticmethod
    def parameters(config, control) -> dict:
        return {"config": config.as_dict(), "control": dict(control.__dict__)}

    def _open(self, config, control, resume: bool) -> None:
        given = self.parameters(config, control)
        if not resume:
            if self.run_json.exists() or self.table.exists():
                raise ValueError(f"output directory {self.path} already holds a run; pass "
                                 "--resume to continue it or choose another --out")
            self.path.mkdir(parents=True, exist_ok=True)
            self.write_json({"schema": SCHEMA, "parameters": given, "status": "started",
                             "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
                             "versions": software_versions()})
            return
        if not self.run_json.exists():
            raise ValueError(f"--resume: {self.run_json} not found (nothing to resume)")
        data = self.read_json()
        saved = data["parameters"]
        # the saved run with today's defaults for what it predates
        saved = self.parameters(type(config).from_dict(saved["config"]),
                                type(control).from_dict(saved["control"]))
        differ = (state_differences(type(config), saved["config"], given["config"])
                  + state_differences(type(control), saved["control"], given["control"]))
        if differ:
            listed = "; ".join(f"{option(n)} (saved {a!r}, given {b!r})" for n, a, b in differ)
            raise ValueError(f"--resume: these parameters differ from the saved run in "
                             f"{self.path} and would change its states: {listed}")
        if "wall_s_running" in data:  # an invocation that was killed: counted to its last state
            data["wall_s"] = data.get("wall_s", 0) + data.pop("wall_s_running")
            data["interrupted_invocations"] = data.get("interrupted_invocations", 0) + 1
        if saved != given:  # a new target or budget: recorded, the states stay valid
            data.setdefault("extended", []).append(
                {"at": time.strftime("%Y-%m-%dT%H:%M:%S"), "from": saved})
        data.update(schema=SCHEMA, parameters=given)
        self.write_json(data)

    # -- run.json ------------------------------------------------------------------------------
    def read_json(self) -> dict:
        try:
            return json.loads(self.run_json.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            rows = self._table_rows()
            raise RunFileError(
                f"{self.run_json} is damaged ({err}). It holds the run's parameters; fix the "
                f"file (e.g. undo a hand edit) and resume again. Nothing else was touched: "
                f"{self.table.name} holds {rows} rows and {self.checkpoint.name} the last "
                "state.") from None

    def write_json(self, data: dict) -> None:
        if self.comm.rank == 0:
            text = json.dumps(data, indent=2, default=_jsonable)
            atomic_write_bytes(self.run_json, text.encode())

    def update_json(self, **fields) -> None:
        if self.comm.rank == 0:
            data = self.read_json()
            data.update(fields)
            self.write_json(data)

    def add_to_json(self, **counts: float) -> None:
        """Add to counters of run.json (0 where absent): totals over every invocation of the
        run, resumes included."""
        if self.comm.rank == 0:
            data = self.read_json()
            data.update({k: data.get(k, 0) + v for k, v in counts.items()})
            self.write_json(data)

    def record_wall(self, seconds: float) -> None:
        """The running invocation's wall time so far, written at each checkpoint: if the
        invocation is killed, the next resume adds it to ``wall_s`` (to its last accepted
        state) instead of losing it."""
        self.update_json(wall_s_running=seconds)

    def end_invocation(self, seconds: float) -> None:
        """Add the ending invocation's wall time to ``wall_s``."""
        if self.comm.rank == 0:
            data = self.read_json()
            data.pop("wall_s_running", None)
            data["wall_s"] = data.get("wall_s", 0) + seconds
            self.write_json(data)

    # -- table and checkpoint --------------------------------------------------------------------
    def _table_rows(self) -> int:
        try:
            with open(self.table) as f:
                return max(sum(1 for _ in f) - 1, 0)
        except OSError:
            return 0

    def write_table(self, rows: list[dict]) -> None:
        if self.comm.rank != 0 or not rows:
            return
        columns = list(rows[0].keys())
        for row in rows[1:]:
            columns += [k for k in row if k not in columns]
        buf = _io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _format(row.get(k, "")) for k in columns})
        atomic_write_bytes(self.table, buf.getvalue().encode())

    def save(self, X, u, box, rows: list[dict], controller: dict) -> None:
        """Checkpoint (rank 0 holds X, u from :meth:`PackingModel.gather_state`)."""
        if self.comm.rank == 0:
            buf = _io.BytesIO()
            np.savez(buf, X=X, u=u, box=np.asarray(box),
                     rows=json.dumps(rows, default=_jsonable),
                     controller=json.dumps(controller, default=_jsonable))
            atomic_write_bytes(self.checkpoint, buf.getvalue())
            self.write_table(rows)
        self.comm.barrier()

    def save_snapshot(self, name: str, X, u, box, row: dict) -> Path:
        """An extra state kept beside the checkpoint (``snapshots/NAME.npz``), e.g. the first
        state past a given φ, for post-processing; same content as a checkpoint."""
        path = self.path / "snapshots" / f"{name}.npz"
        if self.comm.rank == 0:
            path.parent.mkdir(exist_ok=True)
            buf = _io.BytesIO()
            np.savez(buf, X=X, u=u, box=np.asarray(box),
                     row=json.dumps(row, default=_jsonable))
            atomic_write_bytes(path, buf.getvalue())
        self.comm.barrier()
        return path

    def snapshot_names(self) -> set[str]:
        names = None
        if self.comm.rank == 0:
            names = {p.stem for p in (self.path / "snapshots").glob("*.npz")}
        return self.comm.bcast(names, root=0)

    def _snapshot_rows(self) -> list[tuple[str, int, float]]:
        """(name, row, φ) of every readable snapshot, by row."""
        found = []
        for p in sorted((self.path / "snapshots").glob("*.npz")):
            try:
                with np.load(p) as f:
                    row = json.loads(str(f["row"]))
                found.append((p.stem, int(row["step"]), float(row["phi"])))
            except Exception:  # a damaged snapshot is simply not offered
                continue
        return sorted(found, key=lambda s: s[1])

    def _read_checkpoint(self):
        try:
            with np.load(self.checkpoint) as f:
                return (f["X"], f["u"], f["box"], json.loads(str(f["rows"])),
                        json.loads(str(f["controller"])))
        except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError) as err:
            offers = ", ".join(f"{name} (row {row}, φ = {phi:.4f})"
                               for name, row, phi in self._snapshot_rows()) or "none"
            raise RunFileError(
                f"{self.checkpoint} is damaged ({type(err).__name__}: {err}). "
                f"{self.table.name} is intact with {self._table_rows()} rows, but the state "
                f"to continue from is lost. States kept in snapshots/: {offers}; "
                "continue from one of them with --from-snapshot NAME (its later rows are "
                "dropped), or start a new run.") from None

    def load(self):
        """(X, u, box, rows, controller) on every rank, or None if no checkpoint exists;
        RunFileError if it is damaged."""
        data = error = None
        if self.comm.rank == 0 and self.checkpoint.exists():
            try:
                data = self._read_checkpoint()
            except RunFileError as err:
                error = str(err)
        error = self.comm.bcast(error, root=0)
        if error:
            raise RunFileError(error)
        return self.comm.bcast(data, root=0)

    def load_snapshot(self, name: str, controller: dict):
        """(X, u, box, rows, controller) to continue from ``snapshots/NAME.npz``: the table's
        rows up to the snapshot's, the given controller."""
        data = error = None
        if self.comm.rank == 0:
            path = self.path / "snapshots" / f"{name}.npz"
            try:
                with np.load(path) as f:
                    X, u, box = f["X"], f["u"], f["box"]
                    row = json.loads(str(f["row"]))
                rows = [r for r in read_table(self.table) if r["step"] < row["step"]] + [row]
                data = (X, u, box, rows, controller)
            except (OSError, zipfile.BadZipFile, KeyError, ValueError) as err:
                error = f"--from-snapshot: cannot read {path} ({type(err).__name__}: {err})"
        error = self.comm.bcast(error, root=0)
        if error:
            raise RunFileError(error)
        return self.comm.bcast(data, root=0)


def _format(value):
    if isinstance(value, float | np.floating):
        return repr(float(value))  # round-trips exactly
    return value


def _jsonable(value):
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value)}")
