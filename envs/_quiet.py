"""Imported first by ``envs``: third-party import notices that are not the user's concern,
dropped by exact text; nothing else is hidden (other output and every other warning pass
through).

- mujoco-mjx prints "Failed to import warp: …" and "Failed to import mujoco_warp: …" to stdout
  when it is imported without NVIDIA Warp (an optional GPU backend these envs do not use);
  ``import_mjx`` imports it once with exactly those lines filtered out of stdout, and without
  Warp (``PBRL_MJX_WARP=1`` keeps MJX's Warp backend).
- Brax's ``mjcf.load_model`` warns that Brax's own pipelines are not actively maintained (we
  use MJX for physics and only Brax's ``Env`` interface); that one ``UserWarning`` message is
  ignored.
"""

from __future__ import annotations

import contextlib
import io
import os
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
    """Import ``mujoco.mjx`` (if not yet imported) without its Warp notices, and without its Warp
    backend unless ``warp`` is already imported or ``PBRL_MJX_WARP=1``: these envs step MJX's JAX
    implementation, and importing NVIDIA Warp (installed with mujoco_playground) costs ~2.5 CPU
    seconds in every process. ``import warp`` works as usual afterwards; only MJX's
    ``impl="warp"`` is then unavailable in that process."""
    if "mujoco.mjx" in sys.modules:
        return
    block = "warp" not in sys.modules and os.environ.get("PBRL_MJX_WARP", "") != "1"
    if block:
        sys.modules["warp"] = None  # `import warp` raises ImportError: MJX takes its no-Warp path
    quiet = _DropLines(sys.stdout, MJX_NOTICES)
    try:
        with contextlib.redirect_stdout(quiet):
            import mujoco.mjx  # noqa: F401
    finally:
        if block and sys.modules.get("warp", 0) is None:
            del sys.modules["warp"]
        quiet.flush()


def install() -> None:
    """Drop the notices above: mjx's (by importing it quietly) and Brax's warning filter."""
    warnings.filterwarnings("ignore", message=re.escape(BRAX_NOTICE), category=UserWarning)
    import_mjx()


install()
