"""Experiments: each `python -m experiments.NAME [--out DIR] [--seed N] [--smoke]` writes DIR/results.json."""
import os

# XLA's older CPU runtime runs our many-small-op step loops ~1.4x faster on CPU
# (measured with benchmarks.throughput). Only a default: a user's XLA_FLAGS wins.
if "XLA_FLAGS" not in os.environ:  # noqa: SIM102
    os.environ["XLA_FLAGS"] = "--xla_cpu_use_thunk_runtime=false"
