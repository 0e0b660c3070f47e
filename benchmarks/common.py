"""Shared helpers of the benchmarks: the machine description, the results sections and the measurement records."""

import functools
import json
import platform
import re
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

RESULTS = Path(__file__).resolve().parent / "results"
# The one command that regenerates every results file from the committed records.
REGENERATE = "python -m benchmarks all"


def machine_description() -> str:
    """
    :return: CPU model (and whether it has AMX or else AVX-512), logical CPUs, torch with the vectorised kernels it
        picked (``ATEN_CPU_CAPABILITY`` sets them) and its thread count, Python, numpy
    """
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        lines = cpuinfo.read_text().splitlines()
        names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
        flags = next((line for line in lines if line.startswith("flags")), "").split()
        # The widest vector and matrix units: float results, and so a run's course, can differ between machines that
        # differ in them, through the kernels torch picks for them.
        units = " (AMX)" if "amx_bf16" in flags else " (AVX-512)" if "avx512f" in flags else ""
        cpu = f"{names[0] if names else cpu}{units}, {len(names)} logical CPUs"
    kernels = th.backends.cpu.get_cpu_capability()
    return (
        f"{cpu}; torch {th.__version__} ({kernels} kernels), {th.get_num_threads()} intra-op threads; "
        f"Python {platform.python_version()}; numpy {np.__version__}"
    )


@functools.cache
def code_commit() -> str:
    """
    :return: the commit of the code that runs, ``+changes`` after it where the code differs from it ("unknown": no
        git). Read once per process, at the first call, near when the process imported the code: a tree changed
        while it runs does not change what it runs.
    """
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        changes = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "sb3_sap", "benchmarks/*.py", "hyperparams"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit.stdout.strip() + ("+changes" if changes.stdout.strip() else "")


def shown(path: Path) -> str:
    """:return: ``path`` from the repository root when it lies inside, so that committed reports hold no local paths"""
    root = Path(__file__).resolve().parents[1]
    return str(path.resolve().relative_to(root)) if path.resolve().is_relative_to(root) else str(path)


def command_line() -> str:
    """:return: the command that started this process, as a user would type it (quoted for a POSIX shell)"""
    argv = list(sys.argv)
    module = getattr(sys.modules.get("__main__"), "__spec__", None)
    if module is not None and module.name:
        # ``python -m benchmarks.x`` leaves the file's path in argv[0]; show the module, as typed.
        return shlex.join(["python", "-m", module.name.removesuffix(".__main__"), *argv[1:]])
    return shlex.join(["python", *argv])


def marked(name: str, lines: list[str]) -> list[str]:
    """:return: ``lines`` between the markers ``<!-- name -->`` and ``<!-- /name -->``"""
    return [f"<!-- {name} -->", *lines, f"<!-- /{name} -->"]


def replace_section(text: str, name: str, body: str) -> str:
    """
    :param text: a Markdown document holding the markers of ``name``
    :param name: the section's name
    :param body: its new content (ending in a newline)
    :return: ``text`` with the section's content replaced
    """
    begin, end = f"<!-- {name} -->\n", f"<!-- /{name} -->"
    return re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: begin + body + end, text, flags=re.S)


def write_section(path: Path, name: str, lines: list[str], title: str | None = None) -> None:
    """
    Write one marked section of a results file, keeping the rest of the file (its headings and written findings).

    :param path: the Markdown file
    :param name: the section's name (a section not in the file yet is added at its end)
    :param lines: the section's content (markers added here)
    :param title: the heading of a new file
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    text = path.read_text() if path.exists() else f"# {title or path.stem}\n"
    body = "\n".join(lines) + "\n"
    if f"<!-- {name} -->" in text:
        text = replace_section(text, name, body)
    else:
        text = text.rstrip("\n") + "\n\n" + "\n".join(marked(name, lines)) + "\n"
    path.write_text(text)


def write_measurement(path: Path, before: list[str], columns: list[str], rows: list[list[str]], after: list[str]) -> None:
    """
    Write a measurement record: a measured table as its cells were printed, with what was measured how.

    :param path: the JSON file (under ``results/measurements``)
    :param before: the lines before the table (command, machine, setting)
    :param columns: the table's header
    :param rows: its cells
    :param after: the lines after it
    """

    def block(items: list[Any]) -> str:
        return "[\n" + ",\n".join(f"  {json.dumps(item, ensure_ascii=False)}" for item in items) + "\n ]" if items else "[]"

    fields = [f' "before": {block(before)}', f' "columns": {json.dumps(columns, ensure_ascii=False)}']
    fields += [f' "rows": {block(rows)}', f' "after": {block(after)}']
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("{\n" + ",\n".join(fields) + "\n}\n")
    print(f"wrote {shown(path)}: now run python -m benchmarks all")
