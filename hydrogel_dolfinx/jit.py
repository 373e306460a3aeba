"""Forms and expressions compiled with a wait long enough for processes that start together.

FFCx compiles a form in the first process that needs it; every other process that needs the
same form meanwhile waits for the compiled module, by default 10 s, and then raises
``TimeoutError``. Groups of an ensemble, and the workers of a parallel test run, start alike
and ask for the same forms at once, and on a loaded machine compiling a Hessian can take
longer than that. The wait here is :data:`TIMEOUT` seconds unless the user's DOLFINx JIT
options give a longer one.
"""

from __future__ import annotations

import dolfinx.jit
from dolfinx import fem

__all__ = ["TIMEOUT", "expression", "form"]

TIMEOUT = 600  # s; a compile that takes longer has failed, and the error says so


def _options() -> dict:
    return {"timeout": max(TIMEOUT, int(dolfinx.jit.get_options()["timeout"]))}


def form(integrand, **kwargs) -> fem.Form:
    """:func:`dolfinx.fem.form` with the longer wait."""
    return fem.form(integrand, jit_options=_options(), **kwargs)


def expression(e, points, **kwargs) -> fem.Expression:
    """:class:`dolfinx.fem.Expression` with the longer wait."""
    return fem.Expression(e, points, jit_options=_options(), **kwargs)
