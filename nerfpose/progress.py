"""Progress bars for the CLI layers: tqdm on a terminal, sparse lines in logs.

When stderr is not a terminal (CI, ``nerfpose pipeline`` logs, ``nohup``), a bar that redraws ten
times a second writes thousands of lines; here it redraws at most every ``LOG_INTERVAL_S`` seconds
instead. ``NERFPOSE_PROGRESS=0`` turns the bars off, ``=1`` forces terminal behaviour.
"""

from __future__ import annotations

import os
import sys

#: Seconds between redraws when stderr is not a terminal.
LOG_INTERVAL_S = 30.0


def _mode() -> str:
    env = os.environ.get("NERFPOSE_PROGRESS", "").strip().lower()
    if env in ("0", "off", "false", "no"):
        return "off"
    if env in ("1", "on", "true", "yes"):
        return "tty"
    try:
        return "tty" if sys.stderr.isatty() else "log"
    except (AttributeError, ValueError):  # closed or replaced stderr
        return "log"


def progress_kwargs() -> dict:
    """tqdm keyword arguments for the current output: ``disable`` / ``mininterval`` / ``maxinterval``."""
    mode = _mode()
    if mode == "off":
        return {"disable": True}
    if mode == "log":
        return {"mininterval": LOG_INTERVAL_S, "maxinterval": LOG_INTERVAL_S * 4}
    return {}


def progress_bar(iterable=None, **kwargs):
    """``tqdm(iterable, **kwargs)`` with :func:`progress_kwargs` applied (explicit kwargs win)."""
    from tqdm import tqdm

    return tqdm(iterable, **{**progress_kwargs(), **kwargs})
