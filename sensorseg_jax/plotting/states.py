"""Pictures of constructed state spaces (Figs. 3, 6) and of Table 1. Arrays in, PNG out."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ARROWS = {"up": (0, 1), "down": (0, -1), "left": (-1, 0), "right": (1, 0)}


def plane_figure(labels, stages, actions, size, path, title="state space"):
    """Fig. 3: a plane coloured by state (darker = earlier stage), an arrow per state.

    labels: i32[H, W] state slot per pixel (row 0 at y = 0); stages, actions: per slot.
    """
    labels = np.asarray(labels)
    h, w = labels.shape
    used = np.unique(labels)
    max_stage = max(int(np.max(np.asarray(stages)[used])), 1)
    rng = np.random.default_rng(0)
    fig, ax = plt.subplots(figsize=(5.2, 5))
    img = np.zeros((h, w, 3))
    for slot in used:
        shade = 0.25 + 0.65 * (stages[slot] - 1) / max(max_stage - 1, 1)  # early stages darker
        hue = rng.uniform(0.85, 1.15, 3)
        img[labels == slot] = np.clip(shade * hue * np.array([0.6, 0.75, 1.0]), 0, 1)
    ax.imshow(img, origin="lower", extent=(0, size, 0, size), interpolation="nearest")
    from scipy import ndimage

    for slot in used:
        blobs, count = ndimage.label(labels == slot)
        for b in range(1, count + 1):  # one arrow per connected region of the state
            ys, xs = np.nonzero(blobs == b)
            if ys.size < 0.01 * labels.size:
                continue
            cx, cy = (xs.mean() + 0.5) * size / w, (ys.mean() + 0.5) * size / h
            dx, dy = ARROWS.get(actions[slot], (0, 0))
            ax.annotate(
                "",
                xy=(cx + 6 * dx, cy + 6 * dy),
                xytext=(cx - 6 * dx, cy - 6 * dy),
                arrowprops=dict(arrowstyle="->", color="white", lw=1.6),
            )
            ax.text(cx, cy - 4, f"S{stages[slot]}", color="white", fontsize=7, ha="center")
    ax.add_patch(plt.Circle((size / 2, size / 2), 0.05 * size, fill=False, color="orange", lw=1.5))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def slice_ellipsoid(mean, cov, fixed_idx, fixed_val, free_idx):
    """The slice of (x-mu)^T Sigma^-1 (x-mu) <= m+2 at x[fixed_idx] = fixed_val.

    Returns (centre, shape matrix M) of {a : (a-c)^T M^-1 (a-c) <= 1} in the free
    coordinates, or None when the slice is empty.
    """
    mean, cov = np.asarray(mean, float), np.asarray(cov, float)
    m = mean.size
    prec = np.linalg.inv(cov)
    a, b = np.asarray(free_idx), np.asarray(fixed_idx)
    paa, pab = prec[np.ix_(a, a)], prec[np.ix_(a, b)]
    db = np.asarray(fixed_val, float) - mean[b]
    centre = mean[a] - np.linalg.solve(paa, pab @ db)
    schur = prec[np.ix_(b, b)] - pab.T @ np.linalg.solve(paa, pab)
    room = (m + 2.0) - db @ schur @ db
    if room <= 0:
        return None
    return centre, np.linalg.inv(paa) * room


def ellipsoid_slices_figure(
    states,
    names,
    path,
    fixed=(3, 4),
    free=(0, 1, 2),
    fixed_val=(0.0, 0.0),
    title="state space at x4 = x5 = 0",
):
    """Fig. 6: 3-D slices of the 5-D ellipsoids, one panel per cumulative stage."""
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the projection)

    stages = sorted({s["stage"] for s in states})
    panels = stages[:3] if stages else [1]
    fig = plt.figure(figsize=(4.6 * len(panels), 4.4))
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, max(len(stages), 1)))
    for p, upto in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), p + 1, projection="3d")
        for s in states:
            if s["stage"] > upto:
                continue
            sl = slice_ellipsoid(s["mean"], s["cov"], fixed, fixed_val, free)
            if sl is None:
                continue
            centre, shape = sl
            w, vecs = np.linalg.eigh(shape)
            pts = sphere @ (vecs * np.sqrt(np.maximum(w, 0))).T + centre
            ax.plot_wireframe(
                pts[..., 0],
                pts[..., 1],
                pts[..., 2],
                linewidth=0.4,
                color=colours[stages.index(s["stage"])],
                alpha=0.7,
            )
            ax.text(*centre, f"S{s['stage']}{s['action'][:6]}", fontsize=6)
        ax.set_xlabel(names[free[0]], fontsize=7)
        ax.set_ylabel(names[free[1]], fontsize=7)
        ax.set_zlabel(names[free[2]], fontsize=7)
        ax.set_title(f"stages 1..{upto}", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def state_map_figure(
    xs, ys, labels, texts, path, title, xlabel, ylabel, points=None, min_cells: int = 12
):
    """A 2-D slice of a state space (Figs. 8, 14, 18): one colour per state, its edges, a text each.

    labels: i32[len(ys), len(xs)] state per cell (-1: in no state, left white);
    texts: {state: text}, written inside the state near its median cell when it has
    >= min_cells cells; points: optional (x, y, legend label) drawn on top.
    """
    labels = np.asarray(labels)
    extent = (xs[0], xs[-1], ys[0], ys[-1])
    ids = np.unique(labels[labels >= 0])
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    colour = np.ma.masked_where(labels < 0, np.searchsorted(ids, labels) % 20)
    ax.imshow(
        colour,
        origin="lower",
        aspect="auto",
        cmap="tab20",
        vmin=0,
        vmax=19,
        interpolation="nearest",
        extent=extent,
        alpha=0.55,
    )
    edge = np.zeros(labels.shape, bool)  # cells whose neighbour is in another state
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    edge[1:, :] |= labels[1:, :] != labels[:-1, :]
    ax.imshow(
        np.ma.masked_where(~edge, edge.astype(float)),
        origin="lower",
        aspect="auto",
        cmap="gray_r",
        vmin=0,
        vmax=1,
        interpolation="nearest",
        extent=extent,
    )
    for k in ids:
        rows, cols = np.nonzero(labels == k)
        if rows.size >= min_cells and k in texts:  # at the state's own cell nearest its median
            i = np.argmin((rows - np.median(rows)) ** 2 + (cols - np.median(cols)) ** 2)
            ax.text(xs[cols[i]], ys[rows[i]], texts[k], ha="center", va="center", fontsize=7)
    if points is not None:
        px, py, name = points
        ax.scatter(px, py, s=4, c="k", alpha=0.5, label=name)
        ax.legend(loc="upper right", fontsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"states_in_slice": int(ids.size)}


def table1_figure(rows, paper, path):
    """Table 1 as three bar panels: states, search ticks (log), success with 95% CI; paper beside."""
    names = [r["method"] for r in rows]
    x = np.arange(len(rows))
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
    ours = dict(color="tab:blue", width=0.38, label="this run")
    theirs = dict(color="tab:gray", width=0.38, label="paper")
    for ax, key, label in (
        (axes[0], "num_states", "states (ball and goal observed)"),
        (axes[1], "search_ticks", "search time (33 ms ticks)"),
    ):
        ax.bar(x - 0.2, [r[key] for r in rows], **ours)
        ax.bar(x + 0.2, [paper.get(n, {}).get(key) or 0 for n in names], **theirs)
        ax.set_title(label, fontsize=9)
    axes[1].set_yscale("log")
    rates = np.array([r["success_rate"] for r in rows]) * 100
    ci = np.array([r["success_ci95"] for r in rows]) * 100
    axes[2].bar(x - 0.2, rates, yerr=[rates - ci[:, 0], ci[:, 1] - rates], capsize=3, **ours)
    axes[2].bar(
        x + 0.2, [(paper.get(n, {}).get("success_rate") or 0) * 100 for n in names], **theirs
    )
    axes[2].set_title("success rate (%)", fontsize=9)
    axes[2].set_ylim(0, 100)
    for ax in axes:
        ax.set_xticks(x, names, fontsize=8)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def readings_figure(entries, path, methods=("previous_work", "proposed", "fixed_length")):
    """Success of each Table 1 row under each reading's alternative (experiments.readings)."""
    labels = [
        e["alternative"] if e["reading"] == "defaults" else f"{e['reading']}: {e['alternative']}"
        for e in entries
    ]
    y = np.arange(len(entries))
    height = 0.8 / len(methods)
    fig, ax = plt.subplots(figsize=(9, 0.42 * len(entries) + 1.2))
    for i, m in enumerate(methods):
        rates = [100 * e["rows"][m]["success_rate"] if m in e["rows"] else np.nan for e in entries]
        lo_hi = [
            e["rows"][m]["success_ci95"] if m in e["rows"] else (np.nan, np.nan) for e in entries
        ]
        err = np.array([[r - 100 * lo, 100 * hi - r] for r, (lo, hi) in zip(rates, lo_hi)]).T
        ax.barh(
            y + (i - (len(methods) - 1) / 2) * height, rates, height, xerr=err, label=m, capsize=2
        )
    ax.set_yticks(y, labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("success % (95 % CI)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    ax.set_title("Table 1 rows under each open reading (one changed at a time)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
