"""MissionError: invalid mission configuration or journal (one line naming the parameter or file)."""

from __future__ import annotations


class MissionError(ValueError):
    """Invalid planner configuration or an unusable journal.

    The message is one line and names the offending parameter, e.g.
    ``parameter 'passengers': 3 passengers but only 2 stages for carrier 'c1'``. The planner node
    prints it and exits non-zero; raise it with ``raise MissionError(...) from None``.
    """
