"""sb3-sap's benchmarks: each module runs as ``python -m benchmarks.<name>`` from the repository root."""
