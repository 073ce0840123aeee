"""Imported first by ``envs``: third-party import notices that are not the user's concern,
dropped by exact text; nothing else is hidden (other output and every other warning pass
through).

- mujoco-mjx prints "Failed to import warp: …" and "Failed to import mujoco_warp: …" to stdout
  when it is imported without NVIDIA Warp (an optional GPU backend these envs do not use);
  ``import_mjx`` imports it once with exactly those lines filtered out of stdout.
- Brax's ``mjcf.load_model`` warns that Brax's own pipelines are not actively maintained (we
  use MJX for physics and only Brax's ``Env`` interface); that one ``UserWarning`` message is
  ignored.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
import warnings

MJX_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")
BRAX_NOTICE = "Brax System, piplines and environments are not actively being maintained"


class _DropLines(io.TextIOBase):
    """A text stream forwarding complete lines to ``target`` except those starting with one of
    ``prefixes``."""

    def __init__(self, target, prefixes: tuple[str, ...]):
        self.target, self.prefixes, self.pending = target, prefixes, ""

    def write(self, s: str) -> int:
        self.pending += s
        *lines, self.pending = self.pending.split("\n")
        for line in lines:
            if not line.startswith(self.prefixes):
                self.target.write(line + "\n")
        return len(s)

    def flush(self) -> None:
        if self.pending and not self.pending.startswith(self.prefixes):
            self.target.write(self.pending)
        self.pending = ""
        self.target.flush()


def import_mjx() -> None:
    """Import ``mujoco.mjx`` (if not yet imported) without its Warp notices."""
    if "mujoco.mjx" in sys.modules:
        return
    quiet = _DropLines(sys.stdout, MJX_NOTICES)
    with contextlib.redirect_stdout(quiet):
        import mujoco.mjx  # noqa: F401
    quiet.flush()


def install() -> None:
    """Drop the notices above: mjx's (by importing it quietly) and Brax's warning filter."""
    warnings.filterwarnings("ignore", message=re.escape(BRAX_NOTICE), category=UserWarning)
    import_mjx()


install()
