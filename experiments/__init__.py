"""Experiments: each `python -m experiments.NAME [--out DIR] [--seed N] [--smoke]` writes DIR/results.json."""
