"""Trace files of the figures (``paper_figures.py`` draws them) and the methods' colours."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from prc_control.shared import methods as M

COLORS = {m.name: m.color for m in M.TABLE}
LABELS = {m.name: m.label for m in M.TABLE}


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
