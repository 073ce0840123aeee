"""I/O failures while writing a run directory, as one clear error: ``RunIOError`` says what could
not be written, where, why (the OS's reason: no space left, permission denied, read-only file
system, …) and what was kept (the newest complete checkpoint: ``--resume`` continues from it).
The write points of the host loops (``config.json``, ``metrics.csv``, ``summary.json``, plots,
results, checkpoints) run inside ``writing``, which turns an I/O failure into ``RunIOError`` and
re-raises anything else unchanged; the CLI prints its message as one line (rc 1).

orbax writes checkpoints in background threads and logs a failed write with its traceback
(absl ``ERROR`` records, hundreds of lines) before the error reaches the host loop:
``quiet_orbax_io_errors`` drops those records when they are I/O failures, which ``RunIOError``
reports instead; ``quiet_closed_loop_callbacks`` the tracebacks of its writes still in flight.
Host code.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import re
import sys
from collections.abc import Callable

# What an OS error looks like inside another library's message (tensorstore, sqlite): tensorstore
# appends [os_error_code='28'], sqlite says it in words.
_OS_CODE = re.compile(r"os_error_code\s*=\s*'?(\d+)")
_PHRASES = {os.strerror(code): code for code in (errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM,
                                                 errno.EROFS, errno.EIO, errno.EFBIG)}
_PHRASES.update({"database or disk is full": errno.ENOSPC,
                 "attempt to write a readonly database": errno.EROFS, "disk I/O error": errno.EIO})


# How a run directory's newest complete checkpoint is described in a failure's message: set by
# ``engine.checkpoint``, which imports this module (so this one imports nothing of the engine).
describe_kept: Callable[[str], str] | None = None


class RunIOError(OSError):
    """A run's file or checkpoint could not be written. ``what``: which (``"checkpoint 2"``,
    ``"metrics.csv"``); ``path``: where; ``reason``: the OS's reason; ``run_dir``: the run
    directory, whose newest complete checkpoint the message names as kept (read when the message
    is formatted, so it is what survived the failure); ``kept``: what was kept, said otherwise
    (a label store: the labels committed before)."""

    def __init__(self, what: str, path: str, reason: str, run_dir: str | None = None,
                 code: int | None = None, kept: str | None = None):
        super().__init__(code, reason)
        self.what, self.path, self.reason, self.run_dir = what, path, reason, run_dir
        self._kept = kept

    def kept(self) -> str:
        """What the run directory still holds to continue from (``describe_kept``)."""
        if self._kept is not None:
            return self._kept
        if not self.run_dir:
            return "nothing (no run directory)"
        try:
            return describe_kept(self.run_dir) if describe_kept else f"whatever {self.run_dir} holds"
        except Exception:  # the directory itself may be unreadable now
            return f"whatever {self.run_dir} holds (it could not be listed)"

    def __str__(self) -> str:
        return f"could not write {self.what} ({self.path}): {self.reason}; kept: {self.kept()}"


def io_reason(e: BaseException) -> tuple[str, int | None] | None:
    """(the OS's reason, errno) if ``e`` (or an exception it was raised from) is an I/O failure
    of a write: any ``OSError``, or another library's error that carries an OS error (tensorstore's
    ``os_error_code``, sqlite's "database or disk is full"). None otherwise."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, RunIOError):
            return e.reason, e.errno
        if isinstance(e, OSError) and not isinstance(e, (BlockingIOError, ConnectionError)):
            code = e.errno
            text = e.strerror or str(e) or type(e).__name__
            return _with_code(text, code), code
        message = str(e)
        match = _OS_CODE.search(message)
        if match:
            code = int(match.group(1))
            return _with_code(os.strerror(code), code), code
        for phrase, code in _PHRASES.items():
            if phrase in message:
                return _with_code(os.strerror(code), code), code
        e = e.__cause__ or e.__context__
    return None


def _with_code(text: str, code: int | None) -> str:
    name = errno.errorcode.get(code) if isinstance(code, int) else None
    return f"{text} [{name}]" if name else text


@contextlib.contextmanager
def writing(what: str, path: str, run_dir: str | None = None, on_failure=None, kept: str | None = None):
    """Run the block as the write of ``what`` to ``path`` (in ``run_dir``): an I/O failure
    becomes ``RunIOError`` (after ``on_failure()``, a clean-up, if given; ``kept``: what the
    message says was kept, default the run directory's newest checkpoint); anything else passes."""
    try:
        yield
    except RunIOError:
        if on_failure is not None:
            with contextlib.suppress(Exception):
                on_failure()
        raise
    except Exception as e:
        found = io_reason(e)
        if found is None:
            raise
        if on_failure is not None:
            with contextlib.suppress(Exception):
                on_failure()
        raise RunIOError(what, path, found[0], run_dir, found[1], kept=kept) from e


class _OrbaxIOErrors(logging.Filter):
    """Drops orbax's log records of I/O failures (``RunIOError`` reports them, in one line)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if "orbax" not in record.pathname:
            return True
        if record.exc_info and record.exc_info[1] is not None and io_reason(record.exc_info[1]):
            return False
        try:
            message = record.getMessage()
        except Exception:
            return True
        return not (_OS_CODE.search(message) or any(p in message for p in _PHRASES))


_FILTER = _OrbaxIOErrors()


def quiet_closed_loop_callbacks() -> None:
    """A failed read or write of a checkpoint leaves orbax's other array reads / writes in flight;
    they finish on the event loop orbax has closed, and each reports ``RuntimeError('Event loop is
    closed')`` as an unraisable exception (a traceback each, up to seconds later, dozens of them).
    They are noise (the failure itself is reported): those are dropped; every other unraisable
    exception goes on to the hook as it was. Installed once (``Checkpointer``, ``newest_intact``)."""
    previous = sys.unraisablehook
    if getattr(previous, "_pbrl_quiet", False):
        return

    def hook(unraisable):
        e = unraisable.exc_value
        if isinstance(e, RuntimeError) and str(e) == "Event loop is closed":
            return
        previous(unraisable)

    hook._pbrl_quiet = True
    sys.unraisablehook = hook


def quiet_orbax_io_errors() -> None:
    """Install the filter on absl's logger, which orbax logs through (once)."""
    logger = logging.getLogger("absl")
    if _FILTER not in logger.filters:
        logger.addFilter(_FILTER)
