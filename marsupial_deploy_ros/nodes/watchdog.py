"""A bounded middleware teardown: a console script whose ``destroy_node`` / rclpy shutdown does not
return still ends, with one warning line and the node's own exit status.

The teardown runs in rclpy's C++ bindings with the GIL held (``destroy_node`` -> ``rcl_node_fini`` ->
the DDS participant's destruction), so a Python thread or signal handler could not run while it is
stuck. The watchdog is therefore a POSIX timer whose expiry starts a C thread of the C library:
it calls ``quick_exit(status)``, whose one exit handler, ``fflush(NULL)``, writes the warning line
that was put in a private stdio buffer (a duplicate of stderr) when the watchdog was armed. No
Python code runs when it fires. Where the C library lacks these calls (not glibc), a daemon
thread does the same, which covers a teardown that lets Python threads run.
"""

from __future__ import annotations

import ctypes
import os
import threading
from types import SimpleNamespace

_CLOCK_MONOTONIC = 1
_SIGEV_THREAD = 2
_IOFBF = 0
_CALLS = ("timer_create", "timer_settime", "timer_delete", "quick_exit", "fdopen", "setvbuf", "fputs")
_CALLS += ("fflush", "fclose")


class _SigEvent(ctypes.Structure):
    """``struct sigevent`` with the SIGEV_THREAD members (64 bytes on LP64 Linux)."""

    _fields_ = [
        ("value", ctypes.c_void_p),
        ("signo", ctypes.c_int),
        ("notify", ctypes.c_int),
        ("function", ctypes.c_void_p),
        ("attribute", ctypes.c_void_p),
        ("pad", ctypes.c_byte * 32),
    ]


class _Timespec(ctypes.Structure):
    _fields_ = [("sec", ctypes.c_long), ("nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("interval", _Timespec), ("value", _Timespec)]


def _libc() -> SimpleNamespace | None:
    """The C library calls the native watchdog needs, typed, or None without them."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        c = SimpleNamespace(
            **{name: getattr(libc, name) for name in _CALLS},
            at_quick_exit=getattr(libc, "__cxa_at_quick_exit"),
            fpurge=getattr(libc, "__fpurge"),
        )
    except (OSError, AttributeError):
        return None
    if ctypes.sizeof(_SigEvent) != 64 or ctypes.sizeof(ctypes.c_void_p) != 8:
        return None
    pointer, integer = ctypes.c_void_p, ctypes.c_int
    c.fdopen.restype = pointer
    c.fdopen.argtypes = [integer, ctypes.c_char_p]
    c.setvbuf.argtypes = [pointer, ctypes.c_char_p, integer, ctypes.c_size_t]
    c.fputs.argtypes = [ctypes.c_char_p, pointer]
    c.fpurge.argtypes = [pointer]
    c.fclose.argtypes = [pointer]
    c.at_quick_exit.argtypes = [pointer, pointer]
    c.timer_create.argtypes = [integer, ctypes.POINTER(_SigEvent), ctypes.POINTER(pointer)]
    c.timer_settime.argtypes = [pointer, integer, ctypes.POINTER(_Itimerspec), pointer]
    c.timer_delete.argtypes = [pointer]
    return c


_LIBC = _libc()
_exit_flush_registered = False


class TeardownWatchdog:
    """From construction on, `limit` seconds for the teardown; then `text` (written to stderr as it
    stands) and the process exits with `status`, unless `cancel()` came first.

    The caller flushes its own output before arming: what Python still buffers is lost when it fires.
    """

    def __init__(self, text: str, status: int, limit: float) -> None:
        self._lock = threading.Lock()
        self._done = False
        self._timer: ctypes.c_void_p | None = None
        self._file: int | None = None
        self._thread: threading.Timer | None = None
        if _LIBC is None or not self._arm_native(text.encode(errors="replace"), status, limit):
            self._thread = threading.Timer(limit, self._fire, (text, status))
            self._thread.daemon = True
            self._thread.start()

    def _arm_native(self, data: bytes, status: int, limit: float) -> bool:
        global _exit_flush_registered
        libc = _LIBC
        assert libc is not None
        if not _exit_flush_registered:  # quick_exit's handler: fflush(NULL) writes every stdio buffer
            fflush = ctypes.cast(libc.fflush, ctypes.c_void_p).value
            if libc.at_quick_exit(fflush, None) != 0:
                return False
            _exit_flush_registered = True
        try:
            fd = os.dup(2)  # the process's stderr, whatever sys.stderr is
        except OSError:
            return False
        stream = libc.fdopen(fd, b"w")
        if not stream:
            os.close(fd)
            return False
        libc.setvbuf(stream, None, _IOFBF, len(data) + 1)  # held in full until flushed
        libc.fputs(data, stream)
        self._file = stream
        event = _SigEvent(
            value=int(status) & 0xFF,
            notify=_SIGEV_THREAD,
            function=ctypes.cast(libc.quick_exit, ctypes.c_void_p).value,
        )
        timer = ctypes.c_void_p()
        if libc.timer_create(_CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer)) != 0:
            self._close_file()
            return False
        seconds = max(float(limit), 0.001)
        whole = int(seconds)
        spec = _Itimerspec(value=_Timespec(whole, int((seconds - whole) * 1e9)))
        if libc.timer_settime(timer, 0, ctypes.byref(spec), None) != 0:
            libc.timer_delete(timer)
            self._close_file()
            return False
        self._timer = timer
        return True

    def _close_file(self) -> None:
        if self._file is not None and _LIBC is not None:
            _LIBC.fpurge(self._file)  # the line is dropped, never written
            _LIBC.fclose(self._file)
        self._file = None

    def _fire(self, text: str, status: int) -> None:
        with self._lock:  # held for good: cancel() cannot finish the normal way after this
            if self._done:
                return
            try:
                os.write(2, text.encode(errors="replace"))
            finally:
                os._exit(status)

    def cancel(self) -> None:
        """The teardown returned: nothing is printed, the process goes on."""
        with self._lock:
            self._done = True
        if self._thread is not None:
            self._thread.cancel()
        if self._timer is not None and _LIBC is not None:
            _LIBC.timer_delete(self._timer)
            self._timer = None
        self._close_file()
