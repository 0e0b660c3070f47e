"""sb3-sap's benchmarks, one pipeline: protocol -> run/training (records) -> specs/tables/report (results files).

``python -m benchmarks.run`` trains a grid into records, ``python -m benchmarks.measure`` re-measures a timing, and
``python -m benchmarks all`` rewrites every results file from the committed records (``--check``: only compare).
"""
