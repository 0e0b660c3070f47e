"""``python -m benchmarks all [--check]``: regenerate every results file from the committed records (or check them).

Training runs are ``python -m benchmarks.run``; timings are re-measured by ``python -m benchmarks.measure``.
"""

import sys

from benchmarks.report import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    if not argv or argv[0] != "all":
        raise SystemExit("usage: python -m benchmarks all [--check] [--reps N]")
    raise SystemExit(main(argv[1:]))
