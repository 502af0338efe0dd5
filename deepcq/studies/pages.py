"""Where the studies write their pages, their ``--help``, and the check that keeps a command from
overwriting a file the repository tracks unasked.

Every study writes its pages (Markdown, figures) under ``outputs/<study>/docs/`` of the working
directory unless told otherwise (``docs=DIR``, ``--docs DIR``): ``docs=docs`` (what the Makefile's
targets pass) rewrites the committed pages.  A study's key table (:class:`Key`) is the one its parser
reads its defaults from and its ``--help`` prints, so the two cannot disagree.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path


#: the repository this package lies in (when it runs from a checkout)
REPO = Path(__file__).resolve().parents[2]
HELP_FLAGS = ("-h", "--help")
#: what every study's help says of its pages
DOCS_RULE = ("pages go under outputs/<study>/docs/ of the working directory unless docs=DIR is given; "
             "docs=docs rewrites the committed pages (what the Makefile's targets pass)")


def repo_page(docs: Path, name: str) -> Path:
    """A hand-written page a study reads (e.g. ``results_notes.md``): the one beside its pages in
    ``docs`` when there is one, else the repository's committed one."""
    here = Path(docs) / name
    return here if here.exists() else REPO / "docs" / name


@dataclasses.dataclass(frozen=True)
class Key:
    """A ``key=value`` option of a study: its default (a string, as typed; ``path=True``: relative to
    the working directory) and one line of what it means."""

    default: str
    meaning: str
    path: bool = False

    def value(self) -> str:
        return str(Path.cwd() / self.default) if self.path and self.default else self.default


def defaults(keys: dict[str, Key]) -> dict[str, str]:
    """The parser's defaults, from the key table."""
    return {name: key.value() for name, key in keys.items()}


def wants_help(argv: list[str]) -> bool:
    return any(a in HELP_FLAGS for a in argv)


def key_help(usage: str, summary: str, keys: dict[str, Key], writes: str, takes: str, more: str = "") -> str:
    """A study's ``--help``: its usage, every key with its default and meaning, what it writes and
    about how long its defaults take."""
    width = max(len(k) for k in keys) + 2
    lines = [f"usage: {usage}", "", summary, "", "keys (key=value; default in brackets):"]
    for name, key in keys.items():
        shown = key.default if key.default != "" else "none"
        lines.append(f"  {name:<{width}}{key.meaning} [{shown}]")
    if more:
        lines += ["", more.strip()]
    lines += ["", f"writes: {writes}"] + ([f"pages: {DOCS_RULE}"] if "docs" in keys else []) + [f"takes: {takes}"]
    return "\n".join(lines) + "\n"


def print_help(text: str) -> int:
    sys.stdout.write(text)
    return 0
