"""The ``nerfpose`` command: one verb per stage.

Each verb lives in its stage's package as a module with ``add_arguments(parser)`` and
``run(args) -> int``; it is imported only when that verb runs, so ``nerfpose eval`` never imports
torch. Exit status: 0 success, 2 bad input (:class:`nerfpose.errors.InputError`, one line naming the
file, line and field), 1 internal error.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys

from nerfpose.errors import InputError

# verb -> (module, one-line help). Keep sorted by pipeline order.
VERBS: dict[str, tuple[str, str]] = {
    "synth": ("nerfpose.synth.cli", "make a synthetic capture with exact ground truth"),
    "board": ("nerfpose.capture.board_cli", "print a ChArUco/ArUco board at true scale (PNG/PDF)"),
    "capture": ("nerfpose.capture.cli", "frames/video + board -> intrinsics and camera poses (BOP scene)"),
    "label": ("nerfpose.labeling.cli", "automatic object masks and boxes for a captured scene"),
    "reconstruct": ("nerfpose.reconstruct.cli", "OBJ-NeRF: object model, NOCS maps, pseudo-GT poses"),
    "train": ("nerfpose.regress.train_cli", "train the mask + NOCS regressor"),
    "predict": ("nerfpose.regress.predict_cli", "NeRF-enabled PnP+RANSAC -> BOP result CSV"),
    "eval": ("nerfpose.bop_eval.cli", "BOP19/BOP24 evaluation of result CSVs"),
    "check-results": ("nerfpose.bop_eval.check_cli", "validate a result CSV as the BOP server would"),
    "leaderboard": ("nerfpose.bop_eval.leaderboard_cli", "evaluate many CSVs into a leaderboard"),
    "align": ("nerfpose.bop_eval.align_cli", "canonical -> CAD frame offset for CAD-free predictions"),
    "pipeline": ("nerfpose.app.pipeline", "run capture -> label -> reconstruct -> train -> predict -> eval"),
    "demo": ("nerfpose.app.demo", "the whole pipeline on a synthetic capture"),
}


def _available(verb: str) -> bool:
    return importlib.util.find_spec(VERBS[verb][0]) is not None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nerfpose",
        description="Weakly-supervised 6D object pose datasets (NeRF-Pose) and a BOP evaluator.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for verb, (_module, help_) in VERBS.items():
        if _available(verb):
            sub.add_parser(verb, help=help_, add_help=False)
    return parser


def verb_parser(verb: str, parser_class: type[argparse.ArgumentParser] = argparse.ArgumentParser
                ) -> argparse.ArgumentParser:
    """The argument parser of ``nerfpose VERB`` (imports that verb's module)."""
    module = importlib.import_module(VERBS[verb][0])
    parser = parser_class(prog=f"nerfpose {verb}", description=(module.__doc__ or "").strip().split("\n\n")[0])
    module.add_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    top = build_parser()
    # Split "nerfpose [-v] VERB args...": the verb's own parser handles everything after it.
    verbose = False
    while argv and argv[0] in ("-v", "--verbose"):
        verbose = True
        argv.pop(0)
    if not argv or argv[0] in ("-h", "--help"):
        top.print_help()
        return 0 if argv else 2
    verb, rest = argv[0], argv[1:]
    if verb not in VERBS or not _available(verb):
        top.print_usage(sys.stderr)
        avail = ", ".join(v for v in VERBS if _available(v))
        print(f"nerfpose: error: unknown verb '{verb}' (available: {avail})", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    module = importlib.import_module(VERBS[verb][0])
    parser = verb_parser(verb)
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
