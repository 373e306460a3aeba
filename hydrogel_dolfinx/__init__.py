"""hydrogel_dolfinx: multi-body finite-element packings of Flory–Rehner hydrogel particles."""

import os

# One BLAS thread per process unless the user says otherwise. OpenBLAS (numpy's, and the one
# under PETSc/MUMPS) starts a thread per core in every process; with one MPI rank or ensemble
# worker per core that oversubscribes the cores, and its spinning threads made a 2-rank run
# slower than a serial one (benchmarks/data/scaling_threaded_blas.json). Read when each
# library loads, so it must be set before numpy and dolfinx_solver are imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
del _var

try:  # the PyPI binary wheel of DOLFINx must load its PETSc/MPI before dolfinx/petsc4py
    import dolfinx_solver  # noqa: F401
except ImportError:  # DOLFINx from conda-forge, Docker or a source build
    pass

__version__ = "0.1.0"
