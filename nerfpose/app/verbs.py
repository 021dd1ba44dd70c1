"""The stage verbs of ``nerfpose`` and how one runs: the table the command and the pipeline share.

Each verb is a module of its stage with ``add_arguments(parser)`` and ``run(args) -> int``. The
modules are imported here, at the top: their own imports are light (torch, open3d, pycolmap and Ray
are imported inside the functions that need them), so ``nerfpose eval`` still never imports torch.
Exit status of a verb: 0 success, 2 bad input (:class:`nerfpose.errors.InputError`, one line naming
the file, line and field, or an argparse usage error), 1 internal error, 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
import sys
from types import ModuleType

from nerfpose.bop_eval import align_cli, check_cli, leaderboard_cli
from nerfpose.bop_eval import cli as eval_cli
from nerfpose.capture import board_cli
from nerfpose.capture import cli as capture_cli
from nerfpose.errors import InputError
from nerfpose.labeling import cli as label_cli
from nerfpose.reconstruct import cli as reconstruct_cli
from nerfpose.regress import predict_cli, train_cli
from nerfpose.synth import cli as synth_cli

#: verb -> (module, one-line help), in pipeline order.
STAGE_VERBS: dict[str, tuple[ModuleType, str]] = {
    "synth": (synth_cli, "make a synthetic capture with exact ground truth"),
    "board": (board_cli, "print a ChArUco/ArUco board at true scale (PNG/PDF)"),
    "capture": (capture_cli, "frames/video + board -> intrinsics and camera poses (BOP scene)"),
    "label": (label_cli, "automatic object masks and boxes for a captured scene"),
    "reconstruct": (reconstruct_cli, "OBJ-NeRF: object model, NOCS maps, pseudo-GT poses"),
    "train": (train_cli, "train the mask + NOCS regressor"),
    "predict": (predict_cli, "NeRF-enabled PnP+RANSAC -> BOP result CSV"),
    "eval": (eval_cli, "BOP19/BOP24 evaluation of result CSVs"),
    "check-results": (check_cli, "validate a result CSV as the BOP server would"),
    "leaderboard": (leaderboard_cli, "evaluate many CSVs into a leaderboard"),
    "align": (align_cli, "canonical -> CAD frame offset for CAD-free predictions"),
}


def module_parser(module: ModuleType, verb: str,
                  parser_class: type[argparse.ArgumentParser] = argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The argument parser of ``nerfpose VERB``: the module's ``add_arguments`` under a parser whose
    description is the first paragraph of the module's docstring."""
    parser = parser_class(prog=f"nerfpose {verb}", description=(module.__doc__ or "").strip().split("\n\n")[0])
    module.add_arguments(parser)
    return parser


def run_module(module: ModuleType, verb: str, rest: list[str]) -> int:
    """Parse ``rest`` with the verb's parser and run it; returns the exit status (see the module docstring)."""
    parser = module_parser(module, verb)
    try:
        args = parser.parse_args(rest)
    except SystemExit as e:  # argparse: 0 for --help, 2 for usage errors
        return int(e.code or 0)
    try:
        return int(module.run(args) or 0)
    except InputError as e:
        print(f"nerfpose {verb}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"nerfpose {verb}: interrupted", file=sys.stderr)
        return 130


def verb_parser(verb: str, parser_class: type[argparse.ArgumentParser] = argparse.ArgumentParser
                ) -> argparse.ArgumentParser:
    """The argument parser of the stage verb ``nerfpose VERB``."""
    return module_parser(STAGE_VERBS[verb][0], verb, parser_class)


def main(argv: list[str]) -> int:
    """Run one stage verb, ``argv = [VERB, *options]``, as ``nerfpose VERB ...`` would (the pipeline's
    stage runner); an unknown verb exits 2."""
    if not argv or argv[0] not in STAGE_VERBS:
        print(f"nerfpose: error: unknown stage verb {argv[:1]} (known: {', '.join(STAGE_VERBS)})", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")  # no-op when set up
    return run_module(STAGE_VERBS[argv[0]][0], argv[0], argv[1:])
