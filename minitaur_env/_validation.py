"""Argument checks shared by the env, its backends and their parts: one place for each rule of what a value may be.

Every check raises ``ValueError`` naming the argument and the value it got, never ``TypeError``: a knob of
``gym.make`` given a string, ``None``, a complex number or a bool where a count belongs is a bad value like any
other. Booleans are refused wherever a number is expected: Python counts ``True`` as the integer 1, so
``substeps=True`` would otherwise run one physics step without a word.
"""

from __future__ import annotations

import inspect
import numbers
import reprlib
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

#: Array dtype kinds that hold real numbers: signed and unsigned integers, floating point. Not bool ("b"), complex
#: ("c"), strings ("U", "S"), objects ("O"), dates ("M", "m") or records ("V").
REAL_KINDS = "iuf"

_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = 80
_repr.maxlist = _repr.maxtuple = _repr.maxdict = _repr.maxset = 10


def show(value: Any) -> str:
    """``repr(value)``, shortened for long containers and strings, for an error message."""
    if isinstance(value, np.ndarray):
        text = np.array2string(value, max_line_width=10_000, threshold=20, edgeitems=3, separator=", ").replace("\n", "")
        return f"{text} (dtype {value.dtype})"
    return _repr.repr(value)


def _is_real_scalar(value: Any) -> bool:
    # numpy registers its floating and integer scalars with ``numbers``; bool is a Real in Python, np.bool_ is not.
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _bounds_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if high is None:
        if low is None:
            return "a finite number"
        if low == 0:
            return "a positive number" if low_open else "a non-negative number"
        return f"a finite number {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f"a number {'<' if high_open else '<='} {high:g}"
    return f"a number in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def real(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    why: str = "",
) -> float:
    """``value`` as a finite float within the bounds, or ``ValueError`` naming ``name`` and ``value``.

    :param name: the argument's name, as its caller spells it
    :param value: an int or float (Python or numpy); not a bool, a string, a complex number or an array
    :param low: the smallest value allowed (``None``: no bound)
    :param high: the largest value allowed (``None``: no bound)
    :param low_open: exclude ``low`` itself
    :param high_open: exclude ``high`` itself
    :param why: a reason appended to the message (``" (one control period)"``)
    :raises ValueError: for anything else
    """
    number = np.nan
    if _is_real_scalar(value):
        try:
            number = float(value)
        except OverflowError:  # an int beyond the float range
            number = np.nan
    ok = bool(np.isfinite(number))
    if ok and low is not None:
        ok = number > low if low_open else number >= low
    if ok and high is not None:
        ok = number < high if high_open else number <= high
    if not ok:
        raise ValueError(f"{name} must be {_bounds_text(low, high, low_open, high_open)}{why}, got {show(value)}")
    return number


def positive(name: str, value: Any) -> float:
    """``value`` as a finite float > 0 (see :func:`real`)."""
    return real(name, value, low=0.0, low_open=True)


def non_negative(name: str, value: Any) -> float:
    """``value`` as a finite float >= 0 (see :func:`real`)."""
    return real(name, value, low=0.0)


def integer(name: str, value: Any, *, low: int = 1, high: int | None = None) -> int:
    """``value`` as an int in [``low``, ``high``]; Python and numpy integers, not bools and not floats such as ``2.0``.

    :raises ValueError: for anything else
    """
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    ok = ok and int(value) >= low and (high is None or int(value) <= high)
    if not ok:
        if high is not None:
            wanted = f"an integer in [{low}, {high}]"
        else:
            wanted = "a positive integer" if low == 1 else f"an integer >= {low}"
        raise ValueError(f"{name} must be {wanted}, got {show(value)}")
    return int(value)


def flag(name: str, value: Any) -> bool:
    """``value`` as a bool; only ``True`` and ``False`` (Python or numpy), not ``1``, ``"yes"`` or ``None``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {show(value)}")
    return bool(value)


def one_of(name: str, value: Any, choices: Collection[str]) -> str:
    """``value`` if it is one of the string ``choices``.

    :raises ValueError: naming the value and the choices, also for a non-string (a list, an array, ``None``)
    """
    if not (isinstance(value, str) and value in choices):
        raise ValueError(f"unknown {name} {show(value)}; choose one of {sorted(choices)}")
    return value


def _is_sequence(value: Any) -> bool:
    """A tuple, list or 1-d array: ordered and sized (not a string, a dict, a set or a 0-d array)."""
    if isinstance(value, np.ndarray):
        return value.ndim == 1
    return isinstance(value, Sequence) and not isinstance(value, (str, bytes, bytearray))


def pair(name: str, value: Any, *, positive: bool = False, what: str = "") -> tuple[float, float]:
    """``value`` as two finite floats (a tuple, list or array of two numbers; not a string, dict or set).

    :param positive: both must be > 0
    :param what: what the two numbers are, for the message (``"(length, width) in metres"``)
    :raises ValueError: for anything else
    """
    numbers_ok = _is_sequence(value) and len(value) == 2 and all(map(_is_real_scalar, value))
    if numbers_ok:
        try:
            result = (float(value[0]), float(value[1]))
        except OverflowError:
            result = (np.nan, np.nan)
        numbers_ok = bool(np.all(np.isfinite(result))) and (not positive or min(result) > 0)
    if not numbers_ok:
        kind = "positive" if positive else "finite"
        raise ValueError(f"{name} must be two {kind} numbers{' ' + what if what else ''}, got {show(value)}")
    return result


def real_array(name: str, value: Any, shape: tuple[int, ...], *, note: str = "") -> np.ndarray:
    """``value`` as a float64 array of ``shape`` with finite entries.

    The dtype is checked before anything is converted: strings, objects (``None`` among numbers, ints too large for
    int64), complex numbers and bools are refused, where ``np.asarray(value, dtype=float)`` would turn ``"1"`` into
    1.0, drop an imaginary part or take ``True`` for 1.

    :param note: appended to every message (``"; nothing was sent to the motors"``)
    :raises ValueError: for a ragged nesting, another dtype, another shape or a non-finite entry
    """
    try:
        array = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as error:  # ragged nestings, objects numpy cannot take in
        raise ValueError(f"{name} must be an array of real numbers, got {show(value)} ({error}){note}") from None
    if array.dtype.kind not in REAL_KINDS:
        got = show(value) if isinstance(value, np.ndarray) else f"{show(value)} (dtype {array.dtype})"
        raise ValueError(f"{name} must hold real numbers (an integer or floating dtype), got {got}{note}")
    if array.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got shape {array.shape}: {show(value)}{note}")
    with np.errstate(over="ignore"):  # a long double beyond float64 becomes inf, refused just below
        array = array.astype(np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {show(value)}{note}")
    return array


def address(name: str, value: Any) -> tuple[str, int]:
    """``value`` as a network address ``(host, port)``: a non-empty host string and an integer port in 1-65535.

    :raises ValueError: for anything else (``"10.0.0.2:9870"``, a port of 0, ``True`` or ``"9870"``)
    """
    ok = _is_sequence(value) and len(value) == 2
    ok = ok and isinstance(value[0], str) and bool(value[0])
    ok = ok and isinstance(value[1], numbers.Integral) and not isinstance(value[1], bool) and 1 <= value[1] <= 65535
    if not ok:
        raise ValueError(f"{name} must be (host, port) with a host name and an integer port in 1-65535, got {show(value)}")
    return value[0], int(value[1])


def keyword_names(function: Callable[..., Any]) -> tuple[str, ...]:
    """The names ``function`` (or a class's ``__init__``) takes as keywords, from its signature: a parameter added
    there is known here with no list to update."""
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return tuple(name for name, parameter in inspect.signature(function).parameters.items() if parameter.kind in kinds)


def options(name: str, value: Any, known: Iterable[str], reserved: Mapping[str, str] | None = None) -> dict[str, Any]:
    """``value`` (``None`` or a mapping) as a dict whose keys are all ``known``.

    :param name: the argument's name (``"backend_options"``)
    :param known: the keys allowed
    :param reserved: keys that are refused with a reason, where a name of ``known`` is set by someone else
    :raises ValueError: for a non-mapping, or naming the unknown keys and listing the known ones
    """
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ValueError(f"{name} must be a dict or None, got {show(value)}")
    reserved = dict(reserved or {})
    allowed = [key for key in known if key not in reserved]
    for key in value:
        if key in reserved:
            raise ValueError(f"{name} cannot set {key!r}: {reserved[key]}")
    unknown = [key for key in value if key not in allowed]
    if unknown:
        raise ValueError(f"unknown {name} key(s) {', '.join(map(show, unknown))}; known: {', '.join(allowed)}")
    return dict(value)
