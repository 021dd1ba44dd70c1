"""The ``nerfpose`` command: one verb per stage, plus ``pipeline`` and ``demo``.

The evaluator's verbs (:mod:`nerfpose.app.eval_verbs`) are imported at the top and run without the
other stages; any other verb imports the wiring module that holds it (:mod:`nerfpose.app.verbs`,
:mod:`nerfpose.app.pipeline`, :mod:`nerfpose.app.demo`), which imports its stages at its top. Why: an
evaluation's whole-run time includes the start-up, and the capture, labeling and synth stacks (OpenCV
among them) are a large share of it.

Exit status: 0 success, 2 bad input (:class:`nerfpose.errors.InputError`, one line naming the file, line
and field), 1 internal error. ``python -m nerfpose.app.cli`` is the same command.
"""

from __future__ import annotations

import argparse
import logging
import sys
from types import ModuleType

from nerfpose.app.eval_verbs import EVAL_VERBS
from nerfpose.app.runner import VERB_HELP, module_parser, run_module

#: every verb, in pipeline order
VERBS: tuple[str, ...] = tuple(VERB_HELP)


def verb_module(verb: str) -> ModuleType:
    """The module of ``verb`` (``add_arguments``, ``run``); KeyError for an unknown verb."""
    if verb in EVAL_VERBS:
        return EVAL_VERBS[verb]
    # The wiring's own modules, imported here so that the evaluator's verbs start without them.
    if verb == "pipeline":
        from nerfpose.app import pipeline

        return pipeline
    if verb == "demo":
        from nerfpose.app import demo

        return demo
    from nerfpose.app.verbs import STAGE_VERBS

    return STAGE_VERBS[verb][0]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nerfpose",
        description="Weakly-supervised 6D object pose datasets (NeRF-Pose) and a BOP evaluator.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for verb, help_ in VERB_HELP.items():
        sub.add_parser(verb, help=help_, add_help=False)
    return parser


def verb_parser(verb: str, parser_class: type[argparse.ArgumentParser] = argparse.ArgumentParser
                ) -> argparse.ArgumentParser:
    """The argument parser of ``nerfpose VERB`` (any verb, ``pipeline`` and ``demo`` included)."""
    return module_parser(verb_module(verb), verb, parser_class)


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
    if verb not in VERB_HELP:
        top.print_usage(sys.stderr)
        print(f"nerfpose: error: unknown verb '{verb}' (available: {', '.join(VERBS)})", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return run_module(verb_module(verb), verb, rest)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
