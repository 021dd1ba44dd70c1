"""The evaluator's verbs (``eval``, ``check-results``, ``leaderboard``, ``align``): the ``nerfpose``
command runs them from this table, which imports bop_eval alone.

Why a table of their own: the evaluator is run on result files, many at a time and on clusters, and
its whole-run time includes the start-up; the other stages' modules (OpenCV, the capture, labeling
and synth stacks) are not imported for it. :mod:`nerfpose.app.verbs` holds every stage verb.
"""

from __future__ import annotations

from types import ModuleType

from nerfpose.bop_eval import align_cli, check_cli, leaderboard_cli
from nerfpose.bop_eval import cli as eval_cli

#: verb -> module (``add_arguments``, ``run``).
EVAL_VERBS: dict[str, ModuleType] = {
    "eval": eval_cli,
    "check-results": check_cli,
    "leaderboard": leaderboard_cli,
    "align": align_cli,
}
