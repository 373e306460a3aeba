"""One declaration per parameter: default, unit and help live on the dataclass field.

A run's parameters are frozen dataclasses (:class:`~hydrogel_dolfinx.config.PackingConfig`,
:class:`~hydrogel_dolfinx.protocols.stepping.CompressionControl`) whose fields are made by
:func:`parameter`. The command line builds its options from those fields
(:func:`add_options`, :func:`values_from`), so a default is written once. Every check that
fails raises :class:`ParameterError`, which names the parameter (and hence the option).

``states=False`` marks a parameter that does not change the states a run computes (a target,
a step budget, a preset name whose effect is stored in other parameters): it may differ when a
finished or interrupted run is resumed. Everything else must match the saved run.

This module imports nothing heavy (no DOLFINx), so the command line stays light.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ParameterError", "Spec", "add_options", "check_positive", "default_text", "from_dict",
           "option",
           "parameter", "parse_fraction", "specs", "state_differences", "values_from"]


class ParameterError(ValueError):
    """Bad value of the parameter ``name``; the message starts with that name."""

    def __init__(self, name: str, message: str):
        self.parameter = name
        self.detail = message  # without the name, for a caller that names the option itself
        super().__init__(message if message.startswith(name) else f"{name}: {message}")


def parse_fraction(text: str) -> float:
    """Parse ``"1/133"``, ``"0.05"`` or ``"5e-2"`` into a finite float.

    Raises ``ValueError`` quoting ``text`` if it is not a number or a ratio ``a/b`` of two.
    """
    parts = str(text).strip().split("/")
    try:
        if len(parts) == 1:
            value = float(parts[0])
        elif len(parts) == 2:
            value = float(parts[0]) / float(parts[1])
        else:
            raise ValueError
    except (ValueError, ZeroDivisionError):
        raise ValueError(f"cannot parse {text!r} as a number or a fraction a/b") from None
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not a finite number")
    return value


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in str(text).split(",") if v.strip())
    except ValueError:
        raise ValueError(f"expected a comma list of integers, got {text!r}") from None


PARSERS: dict[str, Callable[[str], Any]] = {
    "float": parse_fraction, "int": int, "str": str, "ints": _int_list}


@dataclass(frozen=True)
class Spec:
    """What the command line and the resume check need to know of a parameter."""

    help: str
    unit: str = ""
    kind: str = "float"  # a key of PARSERS
    states: bool = True
    choices: tuple[str, ...] | None = None
    cli: bool = True
    shown: str | None = None  # the default as help shows it (e.g. "1/133")


def parameter(default, help: str, unit: str = "", *, kind: str | None = None,
              states: bool = True, choices: tuple[str, ...] | None = None,
              cli: bool = True, shown: str | None = None) -> Any:
    """A dataclass field carrying its :class:`Spec` (``kind`` defaults from the default)."""
    if kind is None:
        kind = {bool: "str", int: "int", str: "str", tuple: "ints"}.get(type(default), "float")
    spec = Spec(help=help, unit=unit, kind=kind, states=states, choices=choices, cli=cli,
                shown=shown)
    if isinstance(default, tuple):
        return field(default_factory=lambda: default, metadata={"spec": spec})
    return field(default=default, metadata={"spec": spec})


def specs(cls) -> dict[str, tuple[dataclasses.Field, Spec]]:
    """The declared parameters of a dataclass, in declaration order."""
    return {f.name: (f, f.metadata["spec"]) for f in dataclasses.fields(cls)
            if "spec" in f.metadata}


def option(name: str) -> str:
    """Command-line option of a parameter: ``n_omega`` → ``--n-omega``."""
    return "--" + name.replace("_", "-")


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()


def default_text(f: dataclasses.Field) -> str:
    """A parameter's default as the help shows it."""
    spec, default = f.metadata["spec"], _default(f)
    if spec.shown:
        return spec.shown
    if default is None or default == ():
        return "none"
    return ",".join(map(str, default)) if isinstance(default, tuple) else str(default)


def add_options(parser, cls, skip: tuple[str, ...] = ()) -> None:
    """An option per declared parameter of ``cls``; unset options stay None (the dataclass
    default then applies)."""
    for name, (f, spec) in specs(cls).items():
        if not spec.cli or name in skip:
            continue
        shown = default_text(f)
        unit = f" [{spec.unit}]" if spec.unit else ""
        parser.add_argument(option(name), default=None, metavar=name.upper(),
                            choices=spec.choices,
                            help=f"{spec.help}{unit} (default {shown})".replace("%", "%%"))


def values_from(args, cls) -> dict[str, Any]:
    """The parameters of ``cls`` given on the command line, parsed; ParameterError names the
    bad one."""
    out = {}
    for name, (_, spec) in specs(cls).items():
        text = getattr(args, name, None)
        if text is None:
            continue
        try:
            out[name] = PARSERS[spec.kind](text)
        except (TypeError, ValueError) as err:
            raise ParameterError(name, str(err)) from None
    return out


def from_dict(cls, values: Mapping[str, Any], what: str = "parameters"):
    """``cls(**values)`` with missing parameters at their defaults (runs written before a
    parameter existed); an unknown key is an error naming it."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ParameterError(unknown[0], f"unknown {what} {unknown} (written by a newer "
                             "version of hydrogel_dolfinx?)")
    return cls(**dict(values))


def state_differences(cls, saved: Mapping[str, Any], given: Mapping[str, Any]
                      ) -> list[tuple[str, Any, Any]]:
    """(name, saved, given) for the parameters that change states and differ."""
    out = []
    for name, (_, spec) in specs(cls).items():
        if spec.states and saved.get(name) != given.get(name):
            out.append((name, saved.get(name), given.get(name)))
    return out


def check_positive(obj, *names: str) -> None:
    """ParameterError unless every named attribute is a finite number > 0."""
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ParameterError(name, f"{name} must be > 0, got {value!r}")
