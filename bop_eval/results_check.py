"""Checks of a result CSV beyond its syntax: rotations, finiteness, scores, per-image times, file name.

Used by ``nerfpose eval`` (the first problem is fatal: exit 2, nothing written) and by
``nerfpose check-results`` (every problem is listed).

Decisions (documented in ``docs``/the CLI help):

* R must be close to a rotation: ``max|R^T R - I| <= 0.05`` and ``det R > 0`` (the official LM-O GT
  deviates by up to 9.4e-3, so small deviations are tolerated); otherwise bad input.
* A NaN/inf in R or t is what the official toolkit evaluates as simply wrong: a warning naming the
  line, and the estimate counts as wrong.
* A NaN score makes the toolkit's ordering arbitrary (Python's sort with NaN keys): rejected as bad
  input. +-inf scores are fine (they sort).
* All rows of one image must carry the same time (within 1 ms), as the toolkit requires.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nerfpose.datasets.bop_io import Results
from nerfpose.errors import InputError
from nerfpose.geometry import rotation_deviation

#: Largest tolerated max|R^T R - I| of an estimated rotation.
MAX_ROTATION_DEVIATION = 0.05
#: Largest tolerated difference between the times of one image's rows (s), as the toolkit.
TIME_TOLERANCE_S = 0.001


@dataclass
class CheckReport:
    """Problems (bad input) and warnings (evaluated, but suspicious) of a result file."""

    problems: list[InputError] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    nonfinite_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def parse_result_name(stem: str) -> tuple[str, str, str, str | None]:
    """``METHOD_DATASET-SPLIT[-SPLITTYPE][_ANYTHING]`` -> (method, dataset, split, split_type).

    Split on the first ``_``, then on ``-``, as the toolkit. Raises InputError when it does not parse.
    """
    parts = stem.split("_")
    if len(parts) < 2 or not parts[0] or not parts[1]:
        raise InputError(f"result file name '{stem}' does not match METHOD_DATASET-SPLIT[-TYPE][_ANY]"
                         " (METHOD must not contain '_')", field="file name",
                         hint="or give --dataset and --split")
    ds = parts[1].split("-")
    if len(ds) < 2 or not ds[0] or not ds[1]:
        raise InputError(f"result file name '{stem}': '{parts[1]}' is not DATASET-SPLIT[-TYPE]", field="file name",
                         hint="or give --dataset and --split")
    return parts[0], ds[0], ds[1], (ds[2] if len(ds) > 2 and ds[2] else None)


def result_file_target(path: Path, name: str, dataset: str | None, split: str | None,
                       split_type: str | None) -> tuple[str, str, str | None]:
    """The (dataset, split, split type) a result file is scored on: the given ones, the others from its
    name ``name`` (``METHOD_DATASET-SPLIT[_TYPE]``, :func:`parse_result_name`). InputError naming the
    file when it does not exist or its name says none of them."""
    if not path.is_file():
        raise InputError("result file not found", file=path)
    if dataset is not None and split is not None:
        return dataset, split, split_type
    try:
        _, d0, s0, st0 = parse_result_name(name)
    except InputError as e:
        raise InputError(e.message, file=path, field=e.field, hint=e.hint) from None
    return dataset or d0, split or s0, split_type if split_type is not None else st0


def average_time_per_image(res: Results) -> float:
    """Mean over the distinct images present of their first row's time; -1.0 if any time is < 0."""
    if len(res) == 0 or np.any(res.time < 0):
        return -1.0
    keys = res.scene_id * (1 << 32) + res.im_id
    _, first = np.unique(keys, return_index=True)
    # The toolkit averages in order of first appearance; the sum order changes the last bit only.
    first.sort()
    return float(np.mean(res.time[first]))


def check_results(res: Results, path: str | None = None) -> CheckReport:
    """All content problems of parsed results (see the module docstring)."""
    path = path if path is not None else res.path
    rep = CheckReport()
    line = res.line
    bad_score = np.flatnonzero(np.isnan(res.score))
    for k in bad_score:
        rep.problems.append(InputError("score is NaN (the ranking would be arbitrary; give a number)",
                                       file=path, line=int(line[k]), field="score"))
    finite = np.all(np.isfinite(res.R.reshape(len(res), 9)), axis=1) & np.all(np.isfinite(res.t), axis=1)
    rep.nonfinite_rows = np.flatnonzero(~finite)
    for k in rep.nonfinite_rows:
        rep.warnings.append(f"{path}:{int(line[k])}: non-finite pose (NaN/inf in R or t): counted as wrong")
    if len(res):
        dev, det = rotation_deviation(np.where(finite[:, None, None], res.R, np.eye(3)))
        bad = np.flatnonzero(finite & ((dev > MAX_ROTATION_DEVIATION) | (det <= 0)))
        for k in bad:
            rep.problems.append(InputError(
                f"R is not a rotation: max|R^T R - I| = {dev[k]:.3g} (tolerance {MAX_ROTATION_DEVIATION}), "
                f"det = {det[k]:.3g}", file=path, line=int(line[k]), field="R"))
        if np.any(~np.isfinite(res.time)):
            for k in np.flatnonzero(~np.isfinite(res.time)):
                rep.problems.append(InputError("time is not a finite number", file=path, line=int(line[k]),
                                               field="time"))
        keys = res.scene_id * (1 << 32) + res.im_id
        _, first, inv = np.unique(keys, return_index=True, return_inverse=True)
        ref = res.time[first][inv]
        with np.errstate(invalid="ignore"):
            diff = np.abs(res.time - ref)
        for k in np.flatnonzero(diff > TIME_TOLERANCE_S):
            f0 = first[inv[k]]
            rep.problems.append(InputError(
                f"time {float(res.time[k])!r} differs from {float(res.time[f0])!r} on line {int(line[f0])} for the same image "
                f"(scene {int(res.scene_id[k])}, image {int(res.im_id[k])}); all rows of an image must carry the "
                f"same time (within {TIME_TOLERANCE_S * 1000:g} ms)", file=path, line=int(line[k]), field="time"))
        if np.any(res.time < 0):
            rep.warnings.append(f"{path}: some times are negative: the average time per image is reported as -1")
    rep.problems.sort(key=lambda e: (e.line or 0, e.field or ""))
    return rep


def raise_first(rep: CheckReport) -> None:
    """Raise the first problem, noting how many there are."""
    if rep.problems:
        e = rep.problems[0]
        more = len(rep.problems) - 1
        if more:
            e = InputError(e.message + f" [and {more} more problem{'s' if more > 1 else ''}; "
                           "`nerfpose check-results` lists them all]", file=e.file, line=e.line, field=e.field)
        raise e

