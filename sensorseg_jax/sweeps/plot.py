"""The summary plot of a sweep: each metric against each block's swept parameter,
mean and standard deviation over seeds, every seed as a dot."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from sensorseg_jax.sweeps.store import OK, flat_row


def is_numeric(values) -> bool:
    """Numbers (not bools) can be an x axis as they are; anything else is categorical."""
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def axis_order(values) -> list:
    """The x values in plotting order: numbers ascending, categories by name."""
    return sorted(values, key=None if is_numeric(values) else str)


def aggregate(rows: list[dict], x: str, metric: str, by: tuple[str, ...] = ()):
    """{by-values: (xs, mean, std, n, [(x, value) per seed])} over status-ok rows; numeric xs
    sorted, categorical ones (names, switches) by name."""
    groups = defaultdict(lambda: defaultdict(list))
    for r in rows:
        v = r.get(metric)
        if r["status"] != OK or v is None or x not in r:
            continue
        groups[tuple(r.get(b) for b in by)][r[x]].append(float(v))
    out = {}
    for g, per_x in groups.items():
        xs = axis_order(per_x)
        vals = [np.asarray(per_x[k]) for k in xs]
        out[g] = (
            xs,
            np.array([v.mean() for v in vals]),
            np.array([v.std(ddof=1) if v.size > 1 else 0.0 for v in vals]),
            np.array([v.size for v in vals]),
            [(k, y) for k in xs for y in per_x[k]],
        )
    return out


def summary_plot(
    records: list[dict], metrics: dict[str, str], path: str | Path, title: str = ""
) -> Path:
    """One row of panels per sweep block (x = its first swept key; further swept keys
    are separate lines), one column per metric. `metrics`: name -> axis label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [flat_row(r) for r in records]
    blocks = {}
    for r in records:
        if r.get("swept"):
            blocks.setdefault(r["block"], (tuple(r["swept"]), r["params"]))
    blocks = dict(sorted(blocks.items()))
    nb, nm = max(len(blocks), 1), max(len(metrics), 1)
    fig, axes = plt.subplots(nb, nm, figsize=(4.2 * nm, 3.3 * nb), squeeze=False)
    for i, (b, (swept, params)) in enumerate(blocks.items()):
        x, by = swept[0], swept[1:]
        fixed = {k: v for k, v in params.items() if k not in swept and k in _block_keys(records, b)}
        label = ", ".join(f"{k}={v}" for k, v in fixed.items())
        block_rows = [r for r in rows if r["block"] == b]
        values = axis_order({r[x] for r in block_rows if x in r})
        numeric = is_numeric(values)
        at = (lambda v: v) if numeric else values.index  # noqa: E731
        for j, (metric, ylabel) in enumerate(metrics.items()):
            ax = axes[i, j]
            for g, (xs, mean, std, n, dots) in aggregate(block_rows, x, metric, by).items():
                name = ", ".join(f"{k}={v}" for k, v in zip(by, g)) or None
                line = ax.errorbar(
                    [at(v) for v in xs],
                    mean,
                    yerr=std,
                    marker="o",
                    ms=4,
                    capsize=3,
                    lw=1.2,
                    ls="-" if numeric else "none",  # categories: no line between them
                    label=name,
                )
                dx, dy = zip(*dots)
                ax.scatter(
                    [at(v) for v in dx],
                    dy,
                    s=14,
                    alpha=0.55,
                    color=line[0].get_color(),
                    lw=0,
                    label="one seed" if not by and j == 0 else None,
                )
                ax.set_title(
                    f"{label}\n(mean ± sd over {int(n.max())} seeds)"
                    if label
                    else f"mean ± sd over {int(n.max())} seeds",
                    fontsize=8,
                )
            if not numeric:
                ax.set_xticks(range(len(values)), [str(v) for v in values], fontsize=7)
            ax.set_xlabel(x)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            if by or j == 0:
                ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _block_keys(records, block):
    """Keys a block sets (fixed or swept) beyond the base: those that differ between blocks."""
    mine = [r["params"] for r in records if r["block"] == block]
    others = [r["params"] for r in records if r["block"] != block]
    keys = set(mine[0]) if mine else set()
    if not others:
        return set()
    return {k for k in keys if any(o.get(k) != mine[0].get(k) for o in others)}
