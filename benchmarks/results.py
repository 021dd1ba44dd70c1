"""Write a benchmark's figures into ``benchmarks/RESULTS.md``, one section per benchmark.

Each benchmark script calls :func:`record` once at the end of a run; the section named ``name`` is
replaced (or appended) with the command line, machine, date, commit and the script's own Markdown
table, so that measured figures live in one report written by the scripts, not in code or docs.
Sections are delimited by ``<!-- section: NAME -->`` / ``<!-- end: NAME -->`` markers; the rest of the
file is left as it is. The file is rewritten atomically (temp file, then rename).

A design document (e.g. ``regress/design.md``) may hold a generated block of a benchmark's figures
beside its prose: :func:`record_block` replaces the text between ``<!-- generated: NAME ... -->`` and
``<!-- end generated: NAME -->`` with the script's table and a line naming the run (command, date,
commit); the prose around it, the contract and the reasoning, is never touched, and a document without
the markers is refused (a script never appends figures to prose).
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"
_HEADER = ("# Benchmark results\n\nWritten by the scripts in `benchmarks/` (each section by the script it "
           "names, via `benchmarks/results.py`); do not edit a section by hand, re-run its script.\n")


def machine() -> str:
    """One line describing this machine: CPU model, core count, OS, Python."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, Python {platform.python_version()}"


def commit() -> str:
    """Short hash of HEAD of the repository the script lives in (``+dirty`` if tracked files other than
    RESULTS.md have changes)."""
    repo = RESULTS.parents[1]
    try:
        h = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"], capture_output=True,
                           text=True, check=True).stdout.strip()
        # RESULTS.md itself does not count: an earlier run's section there is not a change of the code.
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no", "--",
                                ".", ":!benchmarks/RESULTS.md"], capture_output=True, text=True, check=True).stdout.strip()
        return h + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def render_section(name: str, body: str, command: str | None = None) -> str:
    """The Markdown of one section (markers included) for ``name`` with ``body`` (the script's table)."""
    cmd = command if command is not None else " ".join(["python", *sys.argv])
    date = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f"<!-- section: {name} -->\n## {name}\n\n- command: `{cmd}`\n- machine: {machine()}\n"
            f"- date: {date}\n- commit: {commit()}\n\n{body.strip()}\n<!-- end: {name} -->\n")


def record(name: str, body: str, command: str | None = None, path: Path | None = None) -> Path:
    """Replace (or append) section ``name`` of RESULTS.md with ``body``; returns the file written."""
    path = Path(path) if path is not None else RESULTS
    text = path.read_text() if path.exists() else _HEADER
    new = render_section(name, body, command)
    pat = re.compile(rf"<!-- section: {re.escape(name)} -->\n.*?<!-- end: {re.escape(name)} -->\n", re.S)
    text = pat.sub(lambda _m: new, text, count=1) if pat.search(text) else text.rstrip("\n") + "\n\n" + new
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def report(text: str, name: str | None, command: str | None = None) -> None:
    """Print a benchmark's ``text`` and, with a section ``name`` (its ``--record``), write it there
    (:func:`record`): the tail every benchmark script ends with."""
    print(text)
    if name:
        record(name, text, command)


def record_block(doc: Path, name: str, body: str, command: str | None = None) -> Path:
    """Replace the generated block ``name`` of the document ``doc`` with ``body`` (a Markdown table) and
    a line naming the run (command, date, commit); returns ``doc``.

    The block is the text between the line ``<!-- generated: NAME ... -->`` (anything after the name, e.g.
    the script that writes it, is kept) and ``<!-- end generated: NAME -->``, both kept.
    Raises:
        ValueError: ``doc`` has no such block (the markers are written by hand, once, where the table goes).
    """
    doc = Path(doc)
    text = doc.read_text()
    pat = re.compile(rf"(<!-- generated: {re.escape(name)}(?: [^\n]*)? -->\n).*?(<!-- end generated: {re.escape(name)} -->)",
                     re.S)
    if not pat.search(text):
        raise ValueError(f"{doc}: no generated block {name!r} (markers <!-- generated: {name} --> ... "
                         f"<!-- end generated: {name} -->)")
    cmd = command if command is not None else " ".join(["python", *sys.argv])
    date = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    inner = f"{body.strip()}\n\n(written by `{cmd}`, {date}, commit {commit()})\n"
    text = pat.sub(lambda m: m.group(1) + inner + m.group(2), text, count=1)
    tmp = doc.with_suffix(doc.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(doc)
    return doc
