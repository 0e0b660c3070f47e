"""Copy the marked sections of ``benchmarks/results/*.md`` into the README, so that its tables cannot drift.

Usage: ``python -m benchmarks.readme [--check]``

A results file marks a section as ``<!-- name -->`` ... ``<!-- /name -->``; the README holds the same pair of
markers where the section belongs, and this script replaces what is between them with the results file's
text. ``--check`` changes nothing and fails if the README is behind (the test suite checks the same).
"""

import argparse
import sys
from pathlib import Path

from benchmarks.common import RESULTS, marked_sections, replace_section

README = RESULTS.parents[1] / "README.md"


def results_sections(folder: Path = RESULTS) -> dict[str, str]:
    """:return: every marked section of the results files, by name (a name must be unique across them)"""
    sections: dict[str, str] = {}
    where: dict[str, Path] = {}
    for path in sorted(folder.glob("*.md")):
        for name, body in marked_sections(path.read_text()).items():
            if name in sections:
                raise ValueError(f"section {name!r} is marked in both {where[name]} and {path}")
            sections[name], where[name] = body, path
    return sections


def render(text: str, folder: Path = RESULTS) -> str:
    """
    :param text: the README
    :param folder: the results folder
    :return: the README with each marked section replaced by the results file's
    """
    sections = results_sections(folder)
    for name in marked_sections(text):
        if name not in sections:
            raise KeyError(f"the README marks {name!r}, which no file of {folder} has")
        text = replace_section(text, name, sections[name])
    return text


def main(argv: list[str] | None = None) -> int:
    """:return: the exit status (1 with ``--check`` when the README is behind)"""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only say whether the README is up to date")
    parser.add_argument("--readme", type=Path, default=README)
    args = parser.parse_args(argv)
    text = args.readme.read_text()
    updated = render(text)
    if args.check:
        print("README is up to date" if updated == text else "README is behind: run python -m benchmarks.readme")
        return int(updated != text)
    args.readme.write_text(updated)
    print(f"{args.readme}: {len(marked_sections(updated))} sections copied")
    return 0


if __name__ == "__main__":
    sys.exit(main())
