"""The README and the docs against the committed results: what they include exists, and the README renders on PyPI.

The docs (``make docs``) include the files of ``benchmarks/results/`` with MyST's ``include`` directive instead
of copying their tables, so a table cannot drift; these tests check, without building the docs, that every
include points at a file and a marker that exist, that every results file is shown somewhere, and that the
README (the package's long description) has no link that breaks outside the repository.
"""

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RESULTS = ROOT / "benchmarks" / "results"
README = ROOT / "README.md"

# ```{include} path``` or ```{literalinclude} path```, then its ":option: value" lines.
DIRECTIVE = re.compile(r"^```\{(include|literalinclude)\}\s+(\S+)\n((?::[\w-]+:.*\n)*)", re.MULTILINE)
OPTION = re.compile(r"^:([\w-]+):[ \t]*(.*)$", re.MULTILINE)
# Markdown links and images, [text](target) and ![alt](target), and HTML src/href attributes.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)")
HTML_LINK = re.compile(r"""(?:src|href)\s*=\s*["']([^"']+)["']""")


def pages() -> list[Path]:
    return sorted(path for path in DOCS.rglob("*.md") if "_build" not in path.parts)


def includes() -> list[tuple[Path, str, Path, dict[str, str]]]:
    """:return: (page, directive, included file, options) for every include of every docs page"""
    found = []
    for page in pages():
        for directive, target, block in DIRECTIVE.findall(page.read_text()):
            options = {name: value.strip().strip("\"'") for name, value in OPTION.findall(block)}
            found.append((page, directive, (page.parent / target).resolve(), options))
    return found


def test_the_docs_include_files_and_markers_that_exist():
    assert includes(), "no include directive found in docs/"
    for page, directive, target, options in includes():
        where = f"{page.relative_to(ROOT)}: {directive} {target}"
        assert target.is_file(), f"{where} does not exist (was a results file renamed?)"
        text = target.read_text()
        for option in ("start-after", "end-before", "start-at", "end-at"):
            if option in options:
                assert options[option] in text, f"{where}: its {option} {options[option]!r} is not in the file"


def test_every_results_file_is_in_the_docs():
    included = {target for _, _, target, _ in includes()}
    missing = [str(path.relative_to(RESULTS)) for path in sorted(RESULTS.glob("*/*.md")) if path.resolve() not in included]
    assert not missing, f"results files that no docs page includes: {missing}"


def included_text(target: Path, options: dict[str, str]) -> str:
    text = target.read_text()
    if "start-after" in options:
        text = text.split(options["start-after"], 1)[1]
    if "end-before" in options:
        text = text.split(options["end-before"], 1)[0]
    return text


def test_every_image_the_docs_show_exists():
    for page in pages():
        for target in LINK.findall(page.read_text()):
            if target.endswith((".png", ".svg", ".jpg")) and "://" not in target:
                assert (page.parent / target).is_file(), f"{page.relative_to(ROOT)}: image {target} does not exist"
    for page, directive, target, options in includes():
        if directive != "include" or not target.is_file():
            continue
        # With :relative-images: an image path is relative to the included file, as it is in the repository.
        base = target.parent if "relative-images" in options else page.parent
        for image in LINK.findall(included_text(target, options)):
            if image.endswith((".png", ".svg", ".jpg")) and "://" not in image:
                assert (base / image).is_file(), f"{page.relative_to(ROOT)} includes {target.name}, whose {image} is missing"


def test_the_readme_is_short_and_has_no_relative_links():
    text = README.read_text()
    assert len(text.splitlines()) <= 150
    targets = LINK.findall(text) + HTML_LINK.findall(text)
    targets += re.findall(r"^\s*\[[^\]]+\]:\s*(\S+)", text, re.MULTILINE)  # reference-style links
    relative = [target for target in targets if not re.match(r"https?://", target)]
    assert not relative, f"README.md is the package's long description on PyPI, where these break: {relative}"


def test_the_readme_states_only_measured_returns():
    """Every decimal figure of the README's Results paragraph is in the results files it summarises."""
    text = README.read_text()
    results = text.split("## Results", 1)[1].split("\n## ", 1)[0]
    reports = "".join(path.read_text() for path in sorted(RESULTS.glob("*/README.md")))
    figures = re.findall(r"-?\d+\.\d+", results)
    assert figures, "the README's Results section states no figure"
    missing = [figure for figure in figures if figure not in reports]
    assert not missing, f"README figures that no study's README holds: {missing}"


def test_the_sap_page_lists_every_logged_key():
    """Every ``train/`` key that SAP logs (with the defaults, which log them all) has a row in the docs' TensorBoard
    table, and no row names a key it does not log."""
    from sb3_sap import SAP

    model = SAP("MlpPolicy", "Pendulum-v1", learning_starts=50, particle_update_interval=10, seed=0)
    model.learn(100)
    # No dump in 100 steps of 200-step episodes: the last train() call's keys are all still in the logger.
    logged = {key for key in model.logger.name_to_value if key.startswith("train/")}
    documented = set(re.findall(r"^\| `(train/\w+)` \|", (DOCS / "modules" / "sap.md").read_text(), re.MULTILINE))
    assert logged == documented, f"logged only: {logged - documented}; documented only: {documented - logged}"


@pytest.mark.parametrize("name", ["LICENSE", "CHANGELOG.md", "CONTRIBUTING.md"])
def test_the_house_files_exist(name):
    assert (ROOT / name).read_text().strip()


# A command of the benchmarks, to the end of its line of a code block or of its inline code span (which may wrap).
BENCHMARK_COMMAND = re.compile(r"python -m (benchmarks(?:\.\w+)?)((?:[ \t]+[^`\n]*)?)")
FENCED = re.compile(r"^```[^\n]*\n(.*?)^```", re.MULTILINE | re.DOTALL)
INLINE = re.compile(r"`([^`]+)`")
PLACEHOLDERS = {"task": "HalfCheetah-v4", "measure": "speed", "folder": "checkpoints", "step": "10000"}


def documented_commands() -> list[tuple[Path, str, list[str]]]:
    """:return: (file, module, arguments) of every ``python -m benchmarks...`` command written in the README,
    CONTRIBUTING, the docs and the studies' READMEs"""
    files = [README, ROOT / "CONTRIBUTING.md", *pages(), *sorted(RESULTS.glob("*/README.md"))]
    found = []
    for path in files:
        text = path.read_text()
        code = [*FENCED.findall(text), *(span.replace("\n", " ") for span in INLINE.findall(FENCED.sub("", text)))]
        for module, arguments in (command for block in code for command in BENCHMARK_COMMAND.findall(block)):
            # A template's <placeholder> stands for a value of its kind.
            arguments = re.sub(r"<(\w+)>", lambda match: PLACEHOLDERS.get(match[1], match[1]), arguments)
            found.append((path, module, shlex.split(arguments, comments=True)))
    return found


def test_every_documented_benchmark_command_parses():
    from benchmarks import measure, report, run, study

    parsers = {"benchmarks.run": run.parser, "benchmarks.report": report.parser, "benchmarks.study": study.parser}
    parsers["benchmarks.measure"] = measure.parser
    commands = documented_commands()
    assert {module for _, module, _ in commands} >= {*parsers, "benchmarks"}
    for path, module, arguments in commands:
        if module == "benchmarks":  # python -m benchmarks all [--check]: the report's options after "all"
            assert arguments[:1] == ["all"], f"{path.relative_to(ROOT)}: python -m benchmarks {shlex.join(arguments)}"
            module, arguments = "benchmarks.report", arguments[1:]
        try:
            parsers[module]().parse_args(arguments)
        except SystemExit:
            pytest.fail(f"{path.relative_to(ROOT)}: `python -m {module} {shlex.join(arguments)}` does not parse")
