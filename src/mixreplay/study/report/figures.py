"""The report's figures: learning curves with 95% bootstrap bands over seeds (matplotlib, Agg).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mixreplay.fileio import atomic_target
from mixreplay.study.report.loading import ALL_METRICS
from mixreplay.study.report.statistics import bootstrap_ci


def plot_metric(data: dict[str, Any], metric: str, path: Path) -> Path:
    """One PNG: the metric against episodes, a line per p and its 95% band over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    label, _ = ALL_METRICS[metric]
    episodes = data["episodes"]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    cmap = plt.get_cmap("viridis")
    ps = list(data["by_p"])
    for i, p in enumerate(ps):
        a = data["by_p"][p][metric]
        stats = np.array([bootstrap_ci(a[:, j], seed=j) for j in range(a.shape[1])])
        color = cmap(0.9 * i / max(len(ps) - 1, 1))
        ax.plot(episodes, stats[:, 0], marker="o", ms=3, color=color,
                label=f"p = {p:g} ({a.shape[0]} seeds)")
        if np.isfinite(stats[:, 1]).any():
            ax.fill_between(episodes, stats[:, 1], stats[:, 2], color=color, alpha=0.2, lw=0)
    ax.set_xlabel("training episodes")
    ax.set_ylabel(label)
    if metric.startswith("success"):
        ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(title="demonstration ratio", fontsize=8)
    policy = f" ({data['policy']} policy)" if "policy" in data else ""
    ax.set_title(f"{label}{policy}: mean over seeds, 95% bootstrap band", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_target(path) as tmp:  # a unique temporary name: concurrent reports are safe
            fig.savefig(tmp, format=path.suffix.lstrip(".") or "png")
    finally:
        plt.close(fig)
    return path


def plot_variants(views: list[dict[str, Any]], path: Path) -> Path:
    """One PNG: a panel of success curves per variant (a line per p, 95% bands over
    seeds), on shared axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(views)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), dpi=110,
                             sharex=True, sharey=True, squeeze=False)
    cmap = plt.get_cmap("viridis")
    for ax, v in zip(axes.flat, views, strict=False):
        data = v["data"]
        ps = list(data["by_p"])
        for i, p in enumerate(ps):
            a = data["by_p"][p]["success_rate"]
            stats = np.array([bootstrap_ci(a[:, j], seed=j) for j in range(a.shape[1])])
            color = cmap(0.9 * i / max(len(ps) - 1, 1))
            ax.plot(data["episodes"], stats[:, 0], color=color, lw=1.2, label=f"p = {p:g}")
            if np.isfinite(stats[:, 1]).any():
                ax.fill_between(data["episodes"], stats[:, 1], stats[:, 2], color=color,
                                alpha=0.2, lw=0)
        ax.set_title(v["name"], fontsize=9)
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    for ax in axes.flat[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.supxlabel("training episodes", fontsize=9)
    fig.supylabel("success rate (%)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_target(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return path
