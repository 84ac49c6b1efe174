"""Validation helpers: one style for every check of user input (a clear exception naming the
parameter, never a silent NaN).

Each helper takes the parameter's name (as the user spells it: ``"reward.scale"``,
``"group_accel"``) and the value, and returns the value converted, or raises ``TypeError``
(wrong kind of value) / ``ValueError`` (out of range, not finite, wrong shape).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np

__all__ = [
    "Section",
    "boolean",
    "choice",
    "finite_array",
    "integer",
    "points",
    "real_array",
    "real_number",
]


def real_array(name: str, value: object) -> np.ndarray:
    """``value`` as a float64 array; ``TypeError`` for a non-real dtype.

    Complex numbers would lose their imaginary part silently (numpy only warns), strings,
    dates and arbitrary objects are not numbers: only bool, integer and real floating-point
    input (or sequences of Python numbers) is accepted.
    """
    try:
        arr = np.asarray(value)
    except ValueError as err:  # ragged nesting, e.g. SB3's (action, state) tuple
        raise ValueError(f"{name} must be a rectangular array of numbers ({err})") from None
    if arr.dtype.kind not in "biuf":
        if arr.dtype.kind == "O":
            try:
                return np.asarray(arr.astype(np.float64))
            except (TypeError, ValueError):
                pass
        raise TypeError(f"{name} must be real-valued (int or float), got dtype {arr.dtype}")
    return np.asarray(arr, dtype=np.float64)


def finite_array(name: str, value: object, shape: Sequence[int] | None = None) -> np.ndarray:
    """:func:`real_array` of ``value``, of ``shape`` (if given) and finite, else ``ValueError``."""
    arr = real_array(name, value)
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    return arr


def real_number(
    path: str,
    value: object,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    allow_inf: bool = False,
) -> float:
    """``value`` as a float: ``TypeError`` unless a real number (not a bool), ``ValueError``
    if NaN, infinite (unless ``allow_inf``) or outside ``[lo, hi]`` (``(lo, hi]`` with
    ``lo_open``)."""
    numeric = isinstance(value, (int, float)) or hasattr(value, "__float__")
    if isinstance(value, bool) or not numeric:
        raise TypeError(f"{path} must be a real number, got {type(value).__name__}")
    x = float(value)  # type: ignore[arg-type]
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise ValueError(f"{path} must be finite, got {x}")
    if lo is not None and (x < lo or (lo_open and x <= lo)):
        raise ValueError(f"{path} must be {'>' if lo_open else '>='} {lo}, got {x}")
    if hi is not None and x > hi:
        raise ValueError(f"{path} must be <= {hi}, got {x}")
    return x


def integer(path: str, value: object, *, lo: int | None = None) -> int:
    """``value`` as an int: ``TypeError`` unless an integer (not a bool), ``ValueError`` below
    ``lo``."""
    if isinstance(value, bool) or not hasattr(value, "__index__"):
        raise TypeError(f"{path} must be an integer, got {type(value).__name__}")
    x = int(value)  # type: ignore[call-overload]
    if lo is not None and x < lo:
        raise ValueError(f"{path} must be >= {lo}, got {x}")
    return x


def boolean(path: str, value: object) -> bool:
    """``value`` itself: ``TypeError`` unless a bool."""
    if not isinstance(value, bool):
        raise TypeError(f"{path} must be a bool, got {type(value).__name__}")
    return value


def choice(path: str, value: object, options: tuple[str, ...]) -> str:
    """``value`` itself: ``ValueError`` unless one of the strings ``options``."""
    if not isinstance(value, str) or value not in options:
        raise ValueError(f"{path} must be one of {list(options)}, got {value!r}")
    return value


def points(path: str, value: object, dims: tuple[int, ...]) -> tuple[tuple[float, ...], ...]:
    """A sequence of points, each of length in ``dims``, as a tuple of float tuples."""
    try:
        rows = [tuple(row) for row in value]  # type: ignore[union-attr]
    except TypeError:
        raise TypeError(f"{path} must be a sequence of points") from None
    out = []
    for i, row in enumerate(rows):
        if len(row) not in dims:
            raise ValueError(f"{path}[{i}] must have length in {list(dims)}, got {len(row)}")
        out.append(tuple(real_number(f"{path}[{i}]", v) for v in row))
    return tuple(out)


class Section:
    """Base of the frozen configuration dataclasses: validate and store their own fields.

    ``class SensingConfig(Section, section="sensing")`` names every parameter of its
    errors ``sensing.<field>``; without ``section`` (the top-level config) the field alone.
    """

    section: ClassVar[str] = ""

    def __init_subclass__(cls, section: str = "", **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.section = section

    def _set(self, name: str, value: object) -> None:
        """Store ``value`` as field ``name`` (in ``__post_init__``: the validated, converted
        value replaces the given one)."""
        object.__setattr__(self, name, value)

    def _check(
        self, names: str | tuple[str, ...], check: Callable[..., Any], **bounds: Any
    ) -> None:
        """Validate and store each field ``name``: the value ``check(path, value, **bounds)``
        (one of this module's checkers, whose error names the parameter's ``path``,
        ``section.name``)."""
        prefix = f"{self.section}." if self.section else ""
        for name in (names,) if isinstance(names, str) else names:
            self._set(name, check(prefix + name, getattr(self, name), **bounds))
