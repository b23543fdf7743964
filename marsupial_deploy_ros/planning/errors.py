"""The one error class of the planning core."""


class PlanningError(ValueError):
    """Invalid input to the planning core; the message names the offending field or path.

    Raise it with ``raise PlanningError("field: what is wrong") from None`` so a user sees the
    message, not a traceback through our internals.
    """
