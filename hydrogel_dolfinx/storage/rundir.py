"""Run directories: parameters, per-step table and checkpoints that survive interruption.

A run directory holds

* ``run.json``        parameters, software versions, mesh statistics, status;
* ``<table>.csv``     one row per accepted state (rewritten atomically from the checkpoint, so
                      a kill between two writes never leaves a row without its state);
* ``checkpoint.npz``  the latest accepted state (partition-independent: dry dof coordinates
                      and displacements, sorted), the cell, the step controller and all rows.

Every write goes to a temporary file first and is renamed into place (atomic on POSIX), and
only rank 0 writes.
"""

from __future__ import annotations

import csv
import io as _io
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

__all__ = ["RunDirectory", "software_versions", "atomic_write_bytes"]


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


class RunDirectory:
    """Output folder of one run; ``resume=True`` reopens it, otherwise it must be new/empty."""

    def __init__(self, path, *, table: str, parameters: dict, resume: bool = False,
                 comm: MPI.Comm = MPI.COMM_WORLD):
        self.path = Path(path)
        self.comm = comm
        self.table = self.path / f"{table}.csv"
        self.run_json = self.path / "run.json"
        self.checkpoint = self.path / "checkpoint.npz"
        error = None
        if comm.rank == 0:
            error = self._open(parameters, resume)
        error = comm.bcast(error, root=0)
        if error:
            raise ValueError(error)

    def _open(self, parameters: dict, resume: bool) -> str | None:
        if resume:
            if not self.run_json.exists():
                return f"--resume: {self.run_json} not found (nothing to resume)"
            saved = json.loads(self.run_json.read_text())["parameters"]
            diff = {k: (saved.get(k), v) for k, v in parameters.items() if saved.get(k) != v}
            if diff:
                return f"--resume with other parameters than the saved run: {diff}"
            return None
        if self.run_json.exists() or self.table.exists():
            return (f"output directory {self.path} already holds a run; pass --resume to "
                    "continue it or choose another --out")
        self.path.mkdir(parents=True, exist_ok=True)
        self.write_json({"parameters": parameters, "status": "started",
                         "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
                         "versions": software_versions()})
        return None

    # -- run.json ------------------------------------------------------------------------------
    def read_json(self) -> dict:
        return json.loads(self.run_json.read_text())

    def write_json(self, data: dict) -> None:
        if self.comm.rank == 0:
            text = json.dumps(data, indent=2, default=_jsonable)
            atomic_write_bytes(self.run_json, text.encode())

    def update_json(self, **fields) -> None:
        if self.comm.rank == 0:
            data = self.read_json()
            data.update(fields)
            self.write_json(data)

    # -- table and checkpoint --------------------------------------------------------------------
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

    def load(self):
        """(X, u, box, rows, controller) on every rank, or None if no checkpoint exists."""
        data = None
        if self.comm.rank == 0 and self.checkpoint.exists():
            with np.load(self.checkpoint) as f:
                data = (f["X"], f["u"], f["box"], json.loads(str(f["rows"])),
                        json.loads(str(f["controller"])))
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
