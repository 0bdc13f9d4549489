"""Figures of ``prc-edge identify`` (matplotlib, an optional extra: prc-control[host])."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prc_control.edge.hardware import R_ANGLE, R_P_ACT, R_P_IN, R_P_OUT


def write_figures(result: dict, out: Path) -> list[Path]:
    """``identify_steps.png`` (responses) and ``identify_loops.png`` (hysteresis loops)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    period_s = result["period_s"]
    tr = result["traces"]
    written = []
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    for col, name in enumerate(("step_low", "step_high")):
        r = np.vstack([tr[name]["readings"], tr[name.replace("step", "vent")]["readings"]])
        t = (np.arange(r.shape[0]) + 1) * period_s
        ax = axes[0, col]
        for idx, label in ((R_P_ACT, "actuator chamber"), (R_P_IN, "reservoir P_in"),
                           (R_P_OUT, "reservoir P_out")):
            if np.any(np.isfinite(r[:, idx])):
                ax.plot(t, r[:, idx], label=label)
        ax.set(title=f"step to {tr[name]['commands'][0, 0]:g} kPa, then vent",
               xlabel="Time (s)", ylabel="Pressure (kPa)")
        ax.legend()
        axes[1, col].plot(t, r[:, R_ANGLE])
        axes[1, col].set(xlabel="Time (s)", ylabel="Angle (deg)")
    path = out / "identify_steps.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)
    r, cmd = tr["triangle"]["readings"], tr["triangle"]["commands"]
    n = cmd.shape[0] // result["plan"]["cycles"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    part = slice(n, None)
    x_act = r[part, R_P_ACT] if np.all(np.isfinite(r[:, R_P_ACT])) else cmd[part, 0]
    axes[0].plot(x_act, r[part, R_ANGLE], lw=0.6)
    axes[0].set(title="actuator", xlabel="Chamber pressure (kPa)", ylabel="Angle (deg)")
    if np.all(np.isfinite(r[:, R_P_OUT])):
        x_in = r[part, R_P_IN] if np.all(np.isfinite(r[:, R_P_IN])) else cmd[part, 1]
        axes[1].plot(x_in, r[part, R_P_OUT], lw=0.6)
    axes[1].set(title="reservoir", xlabel="P_in (kPa)", ylabel="P_out (kPa)")
    path = out / "identify_loops.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)
    return written
