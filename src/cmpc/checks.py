"""Checks of user-given numbers at construction: a ValueError that names the field and value.

Booleans are not numbers here (``True`` is an ``int`` in Python), and NaN or inf is rejected
unless a bound says otherwise.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = ["is_real", "is_int", "check_real", "check_int", "check_number", "check_mu", "check_positive", "check_nonnegative"]


def is_real(value: object) -> bool:
    """True for a real number that is not a bool (``True`` is an ``int``; numpy scalars count)."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_int(value: object) -> bool:
    """True for an integer that is not a bool (numpy integers count)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def check_real(
    owner: str,
    name: str,
    value: object,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    unit: str = "",
) -> float:
    """``value`` as a finite float within the given bounds, or a ValueError naming ``owner.name``.

    The message states the allowed range, as an interval when both ends are bounded
    (``"must be in (0, 2]"``), with ``unit`` after it.

    Parameters
    ----------
    owner : str
        The class that checks (``"VehicleParams"``).
    name : str
        The field.
    value : object
        The given value.
    gt, ge : float, optional
        Lower bound, exclusive or inclusive (give at most one).
    lt, le : float, optional
        Upper bound, exclusive or inclusive (give at most one).
    unit : str
        Shown after the bound in the message.

    Raises
    ------
    ValueError
        ``"<owner>.<name> must be ..., got <value>"``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{owner}.{name} must be finite, got {v}")
    low, low_open = (gt, True) if gt is not None else (ge, False)
    high, high_open = (lt, True) if lt is not None else (le, False)
    below = low is not None and (v <= low if low_open else v < low)
    above = high is not None and (v >= high if high_open else v > high)
    if below or above:
        sep = f" {unit}" if unit else ""
        if low is not None and high is not None:
            want = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}{sep}"
        elif low is not None:
            want = f"{'>' if low_open else '>='} {low:g}{sep}"
        else:
            want = f"{'<' if high_open else '<='} {high:g}{sep}"
        raise ValueError(f"{owner}.{name} must be {want}, got {v:g}")
    return v


def check_int(owner: str, name: str, value: object, *, ge: int | None = None) -> int:
    """``value`` as an int (not a bool), at least ``ge``, or a ValueError naming ``owner.name``.

    Parameters
    ----------
    owner : str
        The class that checks.
    name : str
        The field.
    value : object
        The given value.
    ge : int, optional
        The smallest allowed value.

    Raises
    ------
    ValueError
        ``"<owner>.<name> must be an integer ..., got <value>"``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{owner}.{name} must be an integer, got {value!r}")
    if ge is not None and value < ge:
        raise ValueError(f"{owner}.{name} must be an integer >= {ge}, got {value}")
    return int(value)


def check_number(owner: str, name: str, value: object, *, allow_inf: bool = False) -> float:
    """``value`` as a float that is not NaN (nor infinite, unless ``allow_inf``).

    Parameters
    ----------
    owner, name : str
        Class and field named in the error message (``"Road.left"``).
    value : object
        What the user gave.
    allow_inf : bool
        Accept ``+-inf`` (an unbounded interval end).

    Raises
    ------
    ValueError
        ``"<owner>.<name> must be a real number"``, ``"... must not be NaN"`` or
        ``"... must be finite"``, with the value.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{owner}.{name} must be a real number, got {value!r}")
    v = float(value)
    if math.isnan(v):
        raise ValueError(f"{owner}.{name} must not be NaN, got {v}")
    if not allow_inf and math.isinf(v):
        raise ValueError(f"{owner}.{name} must be finite, got {v}")
    return v


def check_mu(owner: str, value: object) -> float:
    """A friction coefficient in (0, 2], or a ValueError naming ``owner.mu``.

    Parameters
    ----------
    owner : str
        Class named in the error message.
    value : object
        What the user gave.
    """
    mu = check_number(owner, "mu", value)
    if not 0.0 < mu <= 2.0:
        raise ValueError(f"{owner}.mu must be in (0, 2], got {mu}")
    return mu


def _as_real(owner: str, name: str, value: object) -> float:
    """``value`` as a float if it is a real number (not a bool), else a ValueError."""
    if not is_real(value):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}")
    return float(value)


def check_positive(owner: str, name: str, value: object) -> float:
    """A finite number > 0, or a ValueError naming ``owner.name``.

    Parameters
    ----------
    owner, name : str
        Class and field named in the message.
    value : object
        What the user gave.
    """
    v = _as_real(owner, name, value)
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{owner}.{name} must be a finite number > 0, got {value}")
    return v


def check_nonnegative(owner: str, name: str, value: object) -> float:
    """A finite number >= 0, or a ValueError naming ``owner.name``.

    Parameters
    ----------
    owner, name : str
        Class and field named in the message.
    value : object
        What the user gave.
    """
    v = _as_real(owner, name, value)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{owner}.{name} must be finite and >= 0, got {value}")
    return v
