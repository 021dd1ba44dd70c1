"""The default install never imports Ray; the evaluator imports neither Ray nor torch."""

from __future__ import annotations

import subprocess
import sys


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys; print(' '.join(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True).stdout
    return set(out.split())


def test_bop_eval_imports_neither_ray_nor_torch():
    mods = _modules_after("import nerfpose.bop_eval, nerfpose.bop_eval.leaderboard, nerfpose.bop_eval.cli, "
                          "nerfpose.bop_eval.leaderboard_cli, nerfpose.cluster, nerfpose.app.pipeline")
    assert not {m for m in mods if m.split(".")[0] in ("ray", "torch")}


def test_cli_parsers_with_ray_options_import_no_ray():
    mods = _modules_after("from nerfpose.app.cli import verb_parser\n"
                          "for v in ('eval', 'leaderboard', 'pipeline'): verb_parser(v)")
    assert not {m for m in mods if m.split(".")[0] == "ray"}
