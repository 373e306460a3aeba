"""hydrogel_dolfinx: multi-body finite-element packings of Flory–Rehner hydrogel particles."""

try:  # the PyPI binary wheel of DOLFINx must load its PETSc/MPI before dolfinx/petsc4py
    import dolfinx_solver  # noqa: F401
except ImportError:  # DOLFINx from conda-forge, Docker or a source build
    pass

__version__ = "0.1.0"
