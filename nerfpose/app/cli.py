"""The ``nerfpose`` command: one verb per stage (:mod:`nerfpose.app.verbs`), plus ``pipeline`` and ``demo``.

Exit status: 0 success, 2 bad input (:class:`nerfpose.errors.InputError`, one line naming the file, line
and field), 1 internal error. ``python -m nerfpose.app.cli`` is the same command.
"""

from __future__ import annotations

import argparse
import logging
import sys
from types import ModuleType

from nerfpose.app import demo, pipeline
from nerfpose.app.verbs import STAGE_VERBS, module_parser, run_module

# verb -> (module, one-line help), in pipeline order.
VERBS: dict[str, tuple[ModuleType, str]] = {
    **STAGE_VERBS,
    "pipeline": (pipeline, "run capture -> label -> reconstruct -> train -> predict -> eval"),
    "demo": (demo, "the whole pipeline on a synthetic capture"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nerfpose",
        description="Weakly-supervised 6D object pose datasets (NeRF-Pose) and a BOP evaluator.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for verb, (_module, help_) in VERBS.items():
        sub.add_parser(verb, help=help_, add_help=False)
    return parser


def verb_parser(verb: str, parser_class: type[argparse.ArgumentParser] = argparse.ArgumentParser
                ) -> argparse.ArgumentParser:
    """The argument parser of ``nerfpose VERB`` (any verb, ``pipeline`` and ``demo`` included)."""
    return module_parser(VERBS[verb][0], verb, parser_class)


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
    if verb not in VERBS:
        top.print_usage(sys.stderr)
        print(f"nerfpose: error: unknown verb '{verb}' (available: {', '.join(VERBS)})", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return run_module(VERBS[verb][0], verb, rest)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
