"""Regression guard of the accuracy benchmarks: a run's figures against a committed baseline JSON.

A benchmark run with ``--guard NAME`` compares the figures it measured with ``benchmarks/baselines/NAME.json``
and exits 1 when one is worse than its baseline by more than the stated tolerance (absolute, in the
figure's own unit); ``--write-baseline NAME`` writes that file from the run (the tolerances given by
the benchmark), to be committed with the change that moved the figure. A baseline holds, per figure,
``value``, ``tolerance`` and ``better`` (``higher`` or ``lower``), and the ``command`` that measured it
(without its scratch folder, ``--work`` / ``--data``), so the check runs on the settings it was made with
(tests/test_benchmark_guards.py runs exactly that command). Figures that got better by more than the
tolerance pass with a note (the baseline is then stale: re-write it). ``--record-figures SECTION``
writes the guarded figures and their baselines into ``benchmarks/RESULTS.md`` (:func:`results.record`:
command, machine, date, commit), so a guarded run's figures are reported where every figure is.

    {"benchmark": "reconstruct_quality", "command": "python benchmarks/reconstruct_quality.py ...",
     "figures": {"blob/iou_heldout": {"value": 0.95, "tolerance": 0.02, "better": "higher"}}}

Import it from a benchmark script as ``import guard`` (a script run as ``python benchmarks/X.py`` has
benchmarks/ on ``sys.path``).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

BASELINES = Path(__file__).resolve().parent / "baselines"


@dataclass(frozen=True)
class Limit:
    """How a figure is judged: its tolerance (absolute, the figure's unit) and which way is better."""

    tolerance: float
    better: str = "higher"  # "higher" | "lower"


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The two options every guarded benchmark takes."""
    ap.add_argument("--guard", default=None, metavar="NAME",
                    help="compare this run's figures with benchmarks/baselines/NAME.json; exit 1 on a regression "
                         "beyond the baseline's tolerance")
    ap.add_argument("--write-baseline", default=None, metavar="NAME",
                    help="write this run's figures as benchmarks/baselines/NAME.json")
    ap.add_argument("--record-figures", default=None, metavar="SECTION",
                    help="write the guarded figures (and the --guard baseline's) into benchmarks/RESULTS.md "
                         "under SECTION")


def compare(figures: dict[str, float], baseline: dict) -> tuple[list[str], list[str]]:
    """(regressions, notes): one line per figure of ``baseline`` worse than it by more than its tolerance
    (or missing, or not a number); notes for those better by more than the tolerance."""
    bad, notes = [], []
    for name, b in baseline["figures"].items():
        v = figures.get(name)
        if v is None or not math.isfinite(float(v)):
            bad.append(f"{name}: no figure in this run (baseline {b['value']:.4g})")
            continue
        v = float(v)
        worse = b["value"] - v if b["better"] == "higher" else v - b["value"]
        line = f"{name}: {v:.4g} vs baseline {b['value']:.4g} (tolerance {b['tolerance']:.4g}, {b['better']} is better)"
        if worse > b["tolerance"]:
            bad.append(line)
        elif -worse > b["tolerance"]:
            notes.append(line)
    return bad, notes


def finish(args: argparse.Namespace, benchmark: str, figures: dict[str, float], limits: dict[str, Limit],
           path: Path = BASELINES, results_path: Path | None = None) -> int:
    """Write and/or check the baseline as the options ask; returns the exit status (0, or 1 on a regression).

    ``limits`` maps each guarded figure (a key of ``figures``) to its :class:`Limit`; other figures
    are not guarded; ``results_path`` is RESULTS.md's (default: benchmarks/RESULTS.md)."""
    rc = 0
    if args.write_baseline:
        out = path / f"{args.write_baseline}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        data = {"benchmark": benchmark,
                "command": "python " + " ".join(shlex.quote(a) for a in ["benchmarks/" + Path(sys.argv[0]).name,
                                                                        *_without_baseline_options(sys.argv[1:])]),
                "figures": {k: {"value": round(float(figures[k]), 6), "tolerance": lim.tolerance, "better": lim.better}
                            for k, lim in limits.items()}}
        out.write_text(json.dumps(data, indent=2) + "\n")
        print(f"guard: baseline written: {out}")
    if args.guard:
        src = path / f"{args.guard}.json"
        baseline = json.loads(src.read_text())
        bad, notes = compare(figures, baseline)
        for n in notes:
            print(f"guard: better than the baseline (re-write it): {n}")
        for b in bad:
            print(f"guard: REGRESSION {b}")
        print(f"guard: {src.name}: {len(baseline['figures']) - len(bad)} of {len(baseline['figures'])} figures "
              "within tolerance")
        rc = 1 if bad else 0
    if getattr(args, "record_figures", None):
        from results import record

        base = json.loads((path / f"{args.guard}.json").read_text())["figures"] if args.guard else {}
        rows = ["| figure | this run | baseline | tolerance | better |", "|---|---|---|---|---|"]
        for k, lim in limits.items():
            b = base.get(k, {})
            rows.append(f"| {k} | {float(figures[k]):.6g} | {b.get('value', '-')} | {lim.tolerance:g} | {lim.better} |")
        print(f"guard: figures recorded: {record(args.record_figures, chr(10).join(rows) + chr(10), path=results_path)}")
    return rc


def _without_baseline_options(argv: list[str]) -> list[str]:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a in ("--guard", "--write-baseline", "--work", "--data"):  # the scratch folder is the runner's
            skip = True
            continue
        if a.startswith(("--guard=", "--write-baseline=", "--work=", "--data=")):
            continue
        out.append(a)
    return out
