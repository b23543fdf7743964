"""The one error class of the planning core, `brief` for quoting values in its messages, and
`carrier_index`, the one check that a key names a carrier of the problem."""

import reprlib
from collections.abc import Sequence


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
    only a prefix is ever formatted. Every error message that quotes a user value uses it.
    """
    try:
        text = _REPR.repr(value)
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
        raise PlanningError(
            f"{field}: unknown carrier {brief(key)} (carriers: {', '.join(map(str, carriers))})"
        ) from None
