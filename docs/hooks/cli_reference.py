"""MkDocs hook: the CLI reference page is generated from the ``plume-rl`` argument parser at build time."""

from __future__ import annotations

import os
from typing import Any

MARKER = "<!-- cli-reference -->"


def cli_reference() -> str:
    """Markdown: ``plume-rl --help``, then each subcommand's ``--help``, as argparse prints them."""
    os.environ["COLUMNS"] = "110"  # argparse wraps to the terminal width; fix it for the page
    from plume_rl.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")  # the subcommands' action
    parts = ["## plume-rl", "", "```text", parser.format_help().rstrip(), "```", ""]
    for name, command in sub.choices.items():
        parts += [f"## plume-rl {name}", "", "```text", command.format_help().rstrip(), "```", ""]
    return "\n".join(parts)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """Replaces :data:`MARKER` on the page that holds it."""
    return markdown.replace(MARKER, cli_reference()) if MARKER in markdown else markdown
