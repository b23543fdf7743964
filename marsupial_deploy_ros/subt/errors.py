"""SubtError: bad input to the SubT pipeline (scan, waypoints, recordings, options)."""

from __future__ import annotations


class SubtError(ValueError):
    """Invalid input to the SubT pipeline; the one-line message names the file, field or option.

    Raise it with ``raise SubtError("waypoints: ...") from None`` so the CLI prints one line.
    """
