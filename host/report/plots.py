"""Figures and trace files in the paper's style (mean +- std band against the reference)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from prc_control.shared import methods as M

COLORS = {m.name: m.color for m in M.TABLE}
LABELS = {m.name: m.label for m in M.TABLE}


def _style(ax) -> None:
    ax.xaxis.set_tick_params(direction="in", top=True)
    ax.yaxis.set_tick_params(direction="in", right=True)


def band_figure(path: Path, title: str, x: np.ndarray, reference: np.ndarray,
                traces: dict[str, tuple[np.ndarray, np.ndarray]], x_label: str,
                y_label: str, error_label: str) -> None:
    """Two panels: outputs (mean +- std over seeds) vs reference, and the errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax1.plot(x, reference, color="black", linewidth=2, label="Reference")
    for method, (mean, std) in traces.items():
        c = COLORS.get(method, None)
        ax1.plot(x, mean, color=c, linewidth=1, label=LABELS.get(method, method))
        ax1.fill_between(x, mean - std, mean + std, color=c, alpha=0.2, edgecolor="none")
        err = reference - mean
        ax2.plot(x, err, color=c, linewidth=1, label=LABELS.get(method, method))
        ax2.fill_between(x, err - std, err + std, color=c, alpha=0.2, edgecolor="none")
    lo, hi = float(np.min(reference)), float(np.max(reference))
    span = hi - lo or 1.0
    ax1.set_ylim(lo - 0.15 * span, hi + 0.3 * span)
    ax2.set_ylim(-0.6 * span, 0.6 * span)
    for ax, yl in ((ax1, y_label), (ax2, error_label)):
        ax.set_xlabel(x_label)
        ax.set_ylabel(yl)
        ax.legend(loc="upper right", fontsize=8)
        _style(ax)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_traces_csv(path: Path, x_name: str, x: np.ndarray, reference: np.ndarray,
                     traces: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """Seed-averaged traces: one row per step, mean and std of every method."""
    path.parent.mkdir(parents=True, exist_ok=True)
    methods = list(traces)
    with path.open("w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow([x_name, "reference"] + [f"{m}_{s}" for m in methods for s in ("mean", "std")])
        cols = [x, reference] + [a for m in methods for a in traces[m]]
        for row in zip(*cols, strict=True):
            out.writerow([f"{v:.9g}" for v in row])
