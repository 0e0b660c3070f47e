"""What the rl-zoo3 start-up hook costs a Python process that never uses rl-zoo3.

Usage: ``python -m benchmarks.startup [--runs 60] [--out benchmarks/results/startup.md]``
Two bare virtual environments of this interpreter are made: one empty, one with the two files that
sb3-sap adds to site-packages for the hook (``sb3_sap_zoo.pth``, ``sb3_sap_zoo_hook.py``). Their
``python -c pass`` start-up is timed in alternation, and ``-X importtime`` reports the hook's own import.
"""

import argparse
import py_compile
import shutil
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

from benchmarks.common import RESULTS, marked, provenance, write_results

ROOT = Path(__file__).resolve().parents[1]


def make_venv(folder: Path, with_hook: bool) -> Path:
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True)
    python = folder / "bin" / "python"
    query = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    purelib = subprocess.run([str(python), "-c", query], check=True, capture_output=True, text=True).stdout.strip()
    if with_hook:
        for name in ("sb3_sap_zoo.pth", "sb3_sap_zoo_hook.py"):
            shutil.copy(ROOT / name, Path(purelib) / name)
        # pip byte-compiles what it installs; do the same, so the hook is not compiled on every start.
        py_compile.compile(str(Path(purelib) / "sb3_sap_zoo_hook.py"), doraise=True)
    return python


def start_up(python: Path) -> float:
    start = time.perf_counter()
    subprocess.run([str(python), "-c", "pass"], check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=60)
    parser.add_argument("--out", type=Path, default=RESULTS / "startup.md")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bare = make_venv(Path(tmp) / "bare", with_hook=False)
        hooked = make_venv(Path(tmp) / "hooked", with_hook=True)
        for python in (bare, hooked):  # warm the file cache
            start_up(python)
        times: dict[Path, list[float]] = {bare: [], hooked: []}
        for _ in range(args.runs):
            for python in (bare, hooked):
                times[python].append(start_up(python))
        modules = subprocess.run(
            [str(hooked), "-c", "import sys; print(sorted(m for m in ('torch', 'rl_zoo3', 'sb3_sap') if m in sys.modules))"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
        importtime = subprocess.run([str(hooked), "-X", "importtime", "-c", "pass"], capture_output=True, text=True).stderr
        hook_line = next(line for line in importtime.splitlines() if "sb3_sap_zoo_hook" in line)

    bare_ms = statistics.median(times[bare]) * 1e3
    hooked_ms = statistics.median(times[hooked]) * 1e3
    lines = [
        "# Interpreter start-up with and without sb3-sap's rl-zoo3 hook",
        "",
        *provenance(f"Platform {sysconfig.get_platform()}; median of {args.runs} alternating runs of `python -c pass`."),
        "",
        *marked(
            "startup",
            [
                "| site-packages | median start-up (ms) |",
                "|---|---|",
                f"| without sb3-sap | {bare_ms:.1f} |",
                f"| with sb3-sap's hook | {hooked_ms:.1f} |",
                f"| difference | {hooked_ms - bare_ms:+.1f} |",
            ],
        ),
        "",
        f"Heavy modules imported at start-up with the hook: {modules} (torch, rl_zoo3 and sb3_sap stay unimported).  ",
        f"`-X importtime` of the hook (self us, cumulative us, module): `{hook_line.split(':', 1)[1].strip()}`",
    ]
    write_results(args.out, lines)


if __name__ == "__main__":
    main()
