"""hydrogel_dolfinx: multi-body finite-element packings of Flory–Rehner hydrogel particles."""

__version__ = "0.1.0"
