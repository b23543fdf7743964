"""RecordingError: a recording cannot be read or written (one line naming the path, topic or field)."""

from __future__ import annotations


class RecordingError(Exception):
    """A recording cannot be read or written; the one-line message names the path or topic.

    Raise it with ``raise RecordingError(...) from None`` so front ends print the line alone.
    """


def one_line(exc: BaseException) -> str:
    """An exception's text on one line (at most 200 characters), for wrapping in a RecordingError."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:200]
