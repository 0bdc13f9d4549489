"""``prc-host simulate characterize``: the command-line face of ``host.simulate.characterize``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from prc_control.host.simulate import characterize as chz

DESCRIPTION = """\
Characterise the simulated plants with the packaged profile (the one every control
method runs against; nothing is tuned here):

  1. quasi-static loops on a slow 0-400 kPa triangle of pressure commands (200 s per
     cycle, second cycle measured, noise-free states): bending angle vs chamber pressure
     of the actuator, P_out vs P_in of the dual-PAM reservoir. Loop width = falling minus
     rising branch at equal pressure (> 0: friction, clockwise). Dead zone = fall of the
     pressure from its peak before the output leaves its peak by a threshold; for the
     reservoir also the fall of P_in before the active bladder moves (friction hold).
  2. steps from rest, 0->200 and 0->400 kPa, then venting 400->0 kPa: 63 % / 90 % times,
     P_out overshoot (peak minus value at the end of the hold) and its 1/e relaxation.
  3. the reservoir as a computer: u ~ U(0, 0.5) held 0.1 s (20 periods), P_in = 800 u
     kPa; features = 4 measured P_out samples per hold (5, 10, 15, 20 periods into it)
     + bias; ridge readout trained on one segment, scored on the next. Memory capacity
     MC = sum_{k=1..20} r^2(yhat_k(t), u(t-k)) (r^2 at k = 0 shown apart) and NARMA-2
     NMSE, target y(t) = 0.4 y(t-1) + 0.4 y(t-1) y(t-2) + 0.6 u(t-1)^3 + 0.1. Baselines
     with the same readout: input-only (u(t) + bias) and a tap-delay line (u(t), ...,
     u(t-3): as many features as the reservoir). Also the reservoir with noise-free P_out.

Reading the memory figures: input-only has MC ~ 0 and NARMA-2 NMSE ~ 1 (the current
input does not enter the target); a 4-tap delay line has MC = 3 exactly. What the
reservoir adds beyond that is the physics' own contribution. Each delay beyond the
memory adds r^2 ~ 1/n_test of chance correlation, so MC carries a small positive bias
(~ 20 / n_test; the input-only row shows it). The reservoir's P_out has almost no dead
zone of its own at fine thresholds: while friction holds the bladder, thermal relaxation
of the sealed gas moves P_out at once; the friction hold is the actuator's counterpart.
"""

EPILOG = """\
examples:
  prc-host simulate characterize                  # print the figures (a few seconds)
  prc-host simulate characterize --out results/ --json results/characterize.json
  prc-host simulate characterize --quick          # 40 s triangles, shorter memory study
  prc-host simulate characterize --seed 3         # other noise and input realisation

files written with --out DIR: characterize_loops.png, characterize_steps.png,
characterize_memory.png.
"""

LABELS = {"reservoir": "dual-PAM reservoir", "reservoir_noise_free": "reservoir, noise-free",
          "input_only": "input only u(t)", "tap_delay": "tap delay u(t..t-3)"}
COLORS = {"reservoir": "tab:blue", "reservoir_noise_free": "tab:cyan",
          "input_only": "tab:gray", "tap_delay": "tab:green"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("characterize", help="loops, steps and memory of the simulated plants",
                       description=DESCRIPTION, epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, metavar="DIR", help="write the three PNG figures")
    p.add_argument("--json", type=Path, metavar="PATH", help="write every figure as JSON")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="actuator noise N, reservoir noise N+1, input sequence N (default 0)")
    p.add_argument("--quick", action="store_true",
                   help="40 s triangles, 5 s step holds, 2400 input holds (for tests)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run, needs=lambda a: ("matplotlib",) if a.out else ())


def run(args: argparse.Namespace) -> int:
    if args.seed < 0:
        raise SystemExit(f"prc-host simulate characterize: --seed {args.seed}: must be >= 0")

    def say(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    result = chz.characterize(chz.quick_settings(args.quick), args.seed,
                              None if args.quiet else say)
    print(format_table(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(chz.to_json(result), indent=2))
        print(f"wrote {args.json}")
    if args.out:
        write_figures(result, args.out)
        print(f"wrote characterize_loops.png, characterize_steps.png, "
              f"characterize_memory.png to {args.out}/")
    return 0


def _ms(t: dict) -> str:
    return f"{1e3 * t['t63_s']:.0f} / {1e3 * t['t90_s']:.0f} ms"


def format_table(r: dict) -> str:
    """Every figure as a two-column text table, one section per experiment."""
    al, rl, a_st, r_st, mem = (r["actuator_loop"], r["reservoir_loop"], r["actuator_steps"],
                               r["reservoir_steps"], r["memory"])
    per = al["loop_period_s"]
    hold = r["settings"]["step_hold_s"]
    dz_a = " / ".join(f"{v:.1f}" for v in al["dead_zone_top_kpa"].values())
    th_a = " / ".join(k.split("_")[0] for k in al["dead_zone_top_kpa"])
    dz_r = " / ".join(f"{v:.2f}" for v in rl["dead_zone_top_kpa"].values())
    th_r = " / ".join(k.split("_")[0] for k in rl["dead_zone_top_kpa"])
    rows: list[tuple[str, str]] = [
        ("# Bending actuator, 0-400 kPa triangle", f"{per:g} s per cycle"),
        ("angle at the top", f"{al['angle_max_deg']:.2f} deg"),
        ("loop width, max (at pressure) / mean",
         f"{al['loop_width_max_deg']:.2f} deg ({al['loop_width_at_kpa']:.0f} kPa) / "
         f"{al['loop_width_mean_deg']:.2f} deg"),
        (f"dead zone at the top, angle drop {th_a} deg", f"{dz_a} kPa"),
        ("pressure step 0->200 kPa, 63 % / 90 %", _ms(a_st["0_200"]["pressure"])
         + f", overshoot {a_st['0_200']['pressure_overshoot_kpa']:.1f} kPa"),
        ("  angle (to its final value)", _ms(a_st["0_200"]["angle"])
         + f", final {a_st['0_200']['angle_final_deg']:.1f} deg"),
        ("pressure step 0->400 kPa, 63 % / 90 %", _ms(a_st["0_400"]["pressure"])
         + f", overshoot {a_st['0_400']['pressure_overshoot_kpa']:.1f} kPa"),
        ("  angle (to its final value)", _ms(a_st["0_400"]["angle"])
         + f", final {a_st['0_400']['angle_final_deg']:.1f} deg"),
        ("vent 400->0 kPa, 63 % / 90 %", "pressure " + _ms(a_st["vent_400_0"]["pressure"])
         + ", angle " + _ms(a_st["vent_400_0"]["angle"])),
        ("residual after venting 1 s / 5 s",
         f"{a_st['vent_400_0']['residual_1s_kpa']:.2f} kPa, "
         f"{a_st['vent_400_0']['residual_1s_deg']:.2f} deg / "
         f"{a_st['vent_400_0']['residual_5s_kpa']:.2f} kPa, "
         f"{a_st['vent_400_0']['residual_5s_deg']:.2f} deg"),
        ("# Dual-PAM reservoir, 0-400 kPa triangle", f"{rl['loop_period_s']:g} s per cycle"),
        ("P_out range", f"{rl['p_out_min_kpa']:.1f} - {rl['p_out_max_kpa']:.1f} kPa"),
        ("loop width, max (at P_in) / mean",
         f"{rl['loop_width_max_kpa']:.2f} kPa ({rl['loop_width_at_kpa']:.0f} kPa) / "
         f"{rl['loop_width_mean_kpa']:.2f} kPa"),
        (f"dead zone at the top, P_out drop {th_r} kPa", f"{dz_r} kPa of P_in (thermal drift)"),
        ("friction hold: P_in drop before the bladder moves", f"{rl['friction_hold_kpa']:.1f} kPa"),
        ("  P_out drift meanwhile (thermal)", f"{rl['p_out_drift_during_hold_kpa']:.2f} kPa"),
    ]
    for name in ("0_200", "0_400"):
        s = r_st[name]
        rows += [(f"step 0->{name[2:]} kPa: P_in 63 % / 90 %", _ms(s["p_in"])
                  + f", overshoot {s['p_in_overshoot_kpa']:.1f} kPa"),
                 ("  P_out 63 % / 90 % of its peak", _ms(s["p_out"])),
                 (f"  P_out peak / after {hold:g} s",
                  f"{s['p_out_peak_kpa']:.1f} kPa at {s['p_out_peak_t_s']:.2f} s / "
                  f"{s['p_out_end_kpa']:.1f} kPa"),
                 ("  overshoot, 1/e relaxation",
                  f"{s['p_out_overshoot_kpa']:.1f} kPa, {s['p_out_relaxation_1e_s']:.2f} s")]
    v = r_st["vent_400_0"]
    rows += [("vent 400->0 kPa, 63 % / 90 %",
              "P_in " + _ms(v["p_in"]) + ", P_out " + _ms(v["p_out"])),
             (f"  P_out dip / after {hold:g} s",
              f"{v['p_out_min_kpa']:.1f} kPa at {v['p_out_min_t_s']:.2f} s / "
              f"{v['p_out_end_kpa']:.1f} kPa")]
    st = r["settings"]
    lines = [f"{a:<52}{b}" if not a.startswith("#") else f"\n{a} ({b})" for a, b in rows]
    lines += ["", f"# Memory and NARMA-2 ({st['train_holds']} train / {st['test_holds']} test "
              f"holds of 0.1 s, features: P_out at periods "
              f"{', '.join(map(str, mem['feature_periods']))} of each hold)",
              f"{'readout features':<28}{'n':>3}{'r2(k=0)':>9}{'r2(k=1)':>9}{'r2(k=2)':>9}"
              f"{'MC(k>=1)':>10}{'NARMA-2 NMSE':>14}"]
    for m, x in mem["methods"].items():
        lines.append(f"{LABELS.get(m, m):<28}{x['features']:>3}{x['r2_k0']:>9.3f}"
                     f"{x['r2'][1]:>9.3f}{x['r2'][2]:>9.3f}{x['mc']:>10.3f}"
                     f"{x['narma2_nmse']:>14.3f}")
    lines.append(f"wall time {r['wall_s']:.1f} s, seed {r['seed']}")
    return "\n".join(lines).lstrip("\n")


def _axes(ax, x_label: str, y_label: str) -> None:
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    ax.xaxis.set_tick_params(direction="in", top=True)
    ax.yaxis.set_tick_params(direction="in", right=True)
    ax.grid(alpha=0.3)


def write_figures(r: dict, out: Path) -> None:
    """Three PNGs in ``out``: loops, step responses, memory function and NARMA-2."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    tr = r["traces"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    a, res = tr["actuator_loop"], tr["reservoir_loop"]
    a1.plot(a["pressure_kpa"], a["angle_deg"], color="tab:red", linewidth=1)
    _axes(a1, "Chamber pressure (kPa)", "Bending angle (deg)")
    a1.set_title(f"Actuator: loop width {r['actuator_loop']['loop_width_max_deg']:.2f} deg")
    a2.plot(res["p_in_kpa"], res["p_out_kpa"], color="tab:blue", linewidth=1)
    _axes(a2, "P_in, active PAM (kPa)", "P_out, passive PAM (kPa)")
    a2.set_title(f"Reservoir: loop width {r['reservoir_loop']['loop_width_max_kpa']:.2f} kPa")
    fig.suptitle(f"Quasi-static loops, 0-400 kPa triangle, "
                 f"{r['actuator_loop']['loop_period_s']:g} s per cycle (noise-free states)")
    fig.tight_layout()
    fig.savefig(out / "characterize_loops.png", dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    hold_s = r["settings"]["step_hold_s"]
    spans = ((0.0, 0.6, "after the step command"), (hold_s, hold_s + 1.0, "after venting"),
             (0.0, 2.0 * hold_s, "from the step, whole record"))
    for row, key, names in ((0, "actuator_steps", ("Pressure (kPa)", "Angle (deg)")),
                            (1, "reservoir_steps", ("P_in (kPa)", "P_out (kPa)"))):
        t = tr[key]["t_s"]
        for col, (t0, t1, what) in enumerate(spans):
            ax = axes[row, col]
            tw = ax.twinx()
            for step, c in (("0_200", "tab:orange"), ("0_400", "tab:purple")):
                p, y = tr[key][step]
                sel = (t[:p.size] >= t0) & (t[:p.size] <= t1)
                ax.plot(t[:p.size][sel] - t0, p[sel], color=c, label=f"step 0->{step[2:]} kPa")
                tw.plot(t[:p.size][sel] - t0, y[sel], color=c, linestyle="--")
            _axes(ax, f"Time {what} (s)", names[0] + " solid")
            tw.set_ylabel(names[1] + " dashed")
        axes[row, 0].legend(loc="lower right", fontsize=7)
    axes[0, 0].set_title("Actuator")
    axes[1, 0].set_title("Reservoir")
    fig.suptitle("Step responses from rest: 0->200 kPa, 0->400 kPa then vent (noise-free)")
    fig.tight_layout()
    fig.savefig(out / "characterize_steps.png", dpi=120)
    plt.close(fig)

    fig, (b1, b2) = plt.subplots(1, 2, figsize=(12, 4.5))
    mem = r["memory"]["methods"]
    for m, x in mem.items():
        b1.plot(np.arange(len(x["r2"])), x["r2"], marker="o", markersize=3,
                color=COLORS.get(m), label=f"{LABELS.get(m, m)}: MC {x['mc']:.2f}")
    _axes(b1, "Delay k (input holds of 0.1 s)", "r^2(yhat_k(t), u(t-k))")
    b1.set_xlim(-0.5, 10.5)
    b1.legend(fontsize=8)
    b1.set_title("Memory function (MC = sum over k >= 1)")
    mt = tr["memory"]
    n = min(200, mt["target"].size)
    b2.plot(mt["target"][:n], color="black", linewidth=1.5, label="NARMA-2 target")
    for m in ("reservoir", "tap_delay", "input_only"):
        b2.plot(mt[m][:n], color=COLORS[m], linewidth=1,
                label=f"{LABELS[m]}: NMSE {mem[m]['narma2_nmse']:.3f}")
    _axes(b2, "Test input hold (0.1 s each)", "y (-)")
    b2.legend(fontsize=8)
    b2.set_title("NARMA-2, test segment")
    fig.tight_layout()
    fig.savefig(out / "characterize_memory.png", dpi=120)
    plt.close(fig)
