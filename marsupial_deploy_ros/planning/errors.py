"""The one error class of the planning core, `brief` for quoting values in its messages,
`carrier_index`, the one check that a key names a carrier of the problem (`unknown_carrier`, its
words), and `at_least` and `positive`, the planners' checks of a numeric option's range."""

import numbers
import reprlib
from collections.abc import Sequence

import numpy as np


class PlanningError(ValueError):
    """Invalid input to the planning core; the message names the offending field or path.

    Raise it with ``raise PlanningError("field: what is wrong") from None`` so a user sees the
    message, not a traceback through our internals.
    """


_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxset = _REPR.maxdict = 4
_REPR.maxstring = _REPR.maxother = 60
_REPR.maxlong = 40


def brief(value: object, limit: int = 60) -> str:
    """A short quotation of `value` for an error message: at most `limit` characters.

    Bounded work whatever the value (a huge, deep or alias-shared structure, a huge integer):
    only a prefix is ever formatted. Every error message that quotes a user value uses it. A numpy
    scalar is quoted as the Python value it holds (``0``, not ``np.int64(0)``).
    """
    try:
        text = _REPR.repr(value.item() if isinstance(value, np.generic) else value)
    except Exception:  # e.g. an int beyond the interpreter's digit limit
        text = f"<{type(value).__name__}>"
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def carrier_index(key: object, carriers: Sequence[str], field: str) -> int:
    """Index of the carrier whose id is ``str(key)`` in `carriers` (the problem's carrier ids).

    The one home of the rule "a key names a carrier of the problem", for a mapping key and a value
    alike: for none, PlanningError ``"<field>: unknown carrier 'x' (carriers: a, b, c)"``.
    """
    try:
        return carriers.index(str(key))
    except ValueError:
        raise PlanningError(f"{field}: {unknown_carrier(key, carriers)}") from None


def unknown_carrier(key: object, carriers: Sequence[str]) -> str:
    """The words of the fault "`key` names no carrier", after its field: ``"unknown carrier 'x'
    (carriers: a, b, c)"``; for a layer that reports the field apart (the mission coordinator)."""
    return f"unknown carrier {brief(key)} (carriers: {', '.join(map(str, carriers))})"


def _shown(value: object) -> str:
    """`value` as a range message quotes it: a float as ``str`` (np.float64(0.5) -> 0.5), else `brief`."""
    return str(value) if isinstance(value, numbers.Real) and not isinstance(value, int) else brief(value)


def at_least(
    field: str, value: object, low: int | float, unit: str = "", *, at_most: int | float | None = None
) -> None:
    """Check that `value` is a number >= `low` (and <= `at_most` when given; an int, a float or a
    numpy scalar; never a bool).

    The one home of the planners' option ranges. Else PlanningError
    ``"<field>: must be >= <low>[ unit], got <value>"`` (with `at_most`: ``"must be in [<low>,
    <at_most>][ unit]"``), for a value out of range, NaN, a bool or a non-number alike.
    """
    number = not isinstance(value, bool) and isinstance(value, numbers.Real)
    if not (number and value >= low and (at_most is None or value <= at_most)):
        what = (f">= {low}" if at_most is None else f"in [{low}, {at_most}]") + (f" {unit}" if unit else "")
        raise PlanningError(f"{field}: must be {what}, got {_shown(value)}") from None


def positive(field: str, value: object, unit: str = "", *, at_most: int | float | None = None) -> None:
    """Check that `value` is a number > 0 (and <= `at_most` when given; never a bool), as `at_least`.

    Else PlanningError ``"<field>: must be > 0[ unit], got <value>"`` (with `at_most`:
    ``"must be in (0, <at_most>][ unit]"``).
    """
    number = not isinstance(value, bool) and isinstance(value, numbers.Real)
    if not (number and value > 0 and (at_most is None or value <= at_most)):
        what = ("> 0" if at_most is None else f"in (0, {at_most}]") + (f" {unit}" if unit else "")
        raise PlanningError(f"{field}: must be {what}, got {_shown(value)}") from None
