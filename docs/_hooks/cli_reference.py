"""MkDocs hook: the CLI reference (docs/cli.md) from the argparse parsers of ``hidyn.cli``.

Every ``<!-- hidyn-cli -->`` marker in a page is replaced at build time by the ``--help`` text of
the ``hidyn`` command and of each subcommand, so the page cannot go stale. The parsers are
taken from the code itself: ``hidyn.cli.main`` (and the ``main`` of each forwarded command) is
called with ``ArgumentParser.parse_args`` intercepted, which hands back the parser it built
instead of parsing.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path
from unittest import mock

#: the repository root: the CLI documented is the one of this tree, installed or not
ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

MARKER = "<!-- hidyn-cli -->"
WIDTH = "80"  # [characters] of the help text, fixed so the page does not depend on a terminal

#: subcommands that forward their options to a parser of their own: name -> (module, argv)
FORWARDED = {
    "bench hqp": ("hidyn.tools.bench_hqp", []),
    "bench controller": ("hidyn.tools.bench_controller", []),
    "bench transport": ("hidyn.tools.bench_transport", []),
    "fuzz": ("hidyn.tools.fuzz", []),
    "soak": ("hidyn.tools.soak", []),
    "compare": ("hidyn.tools.compare", []),
}


class _Captured(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        super().__init__(parser.prog)
        self.parser = parser


def _capture(main, argv: list[str]) -> argparse.ArgumentParser:
    """The parser that ``main(argv)`` builds, without running the command."""

    def parse_args(self, args=None, namespace=None):
        raise _Captured(self)

    with mock.patch.object(argparse.ArgumentParser, "parse_args", parse_args):
        try:
            main(argv)
        except _Captured as captured:
            return captured.parser
    raise RuntimeError(f"{main.__module__}.main did not build a parser")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _section(title: str, parser: argparse.ArgumentParser, level: int) -> list[str]:
    return [f"{'#' * level} `{title}`", "", "```text", parser.format_help().rstrip(), "```", ""]


def cli_reference() -> str:
    """The Markdown of the whole CLI reference."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH
    try:
        from hidyn import cli

        root = _capture(cli.main, ["robots"])
        out = _section("hidyn", root, 2)
        for name, sub in _subparsers(root).items():
            forwarded = [k for k in FORWARDED if k == name or k.startswith(name + " ")]
            if forwarded:
                for key in forwarded:
                    module, argv = FORWARDED[key]
                    main = importlib.import_module(module).main
                    out += _section(f"hidyn {key}", _capture(main, argv), 2)
                continue
            out += _section(f"hidyn {name}", sub, 2)
            for child_name, child in _subparsers(sub).items():
                out += _section(f"hidyn {name} {child_name}", child, 3)
        return "\n".join(out)
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


def on_page_markdown(markdown: str, page, config, files) -> str:
    if MARKER not in markdown:
        return markdown
    return markdown.replace(MARKER, cli_reference())
