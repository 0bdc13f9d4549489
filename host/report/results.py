"""``prc-host results``: the measured tables of ``docs/results.md``, from benchmark JSON.

Every table is rendered from the JSON files the benchmarks write (``make results`` runs
them into one folder), stamped with the date, machine and version they were made on, and
never edited by hand. A missing file leaves its section out and says so.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
from datetime import UTC, datetime
from pathlib import Path

from prc_control.shared.version import version

#: The files ``make results`` writes, the command that wrote each, and its section.
SOURCES = {
    "paper.json": ("prc-host simulate paper --json", "The paper's simulation study (Section 4)"),
    "experiment.json": ("prc-host simulate experiment --json",
                        "The experiment (Section 5) on the simulated actuator"),
    "cost.json": ("prc-edge bench cost --json", "Controller step cost: ESN vs PRC"),
    "loop.json": ("prc-edge bench loop --seconds 60 --floor --json",
                  "The real-time loop (200 Hz, PRC+PD, simulated hardware)"),
    "latency.json": ("prc-host bench latency --seconds 20 --json",
                     "Reference-to-effect latency over zenoh on loopback"),
    "paper_guard.json": ("prc-host simulate paper --methods esn,linear --guard off,slew,hold "
                         "--json", "Guarded start: the paper's study"),
    "experiment_guard.json": ("prc-host simulate experiment --methods linear,prc "
                              "--guard off,slew,hold --seeds 10 --json",
                              "Guarded start: the experiment"),
    "experiment_ftf.json": ("prc-host simulate experiment --methods prc,prc-ftf --prewindowed "
                            "--seeds 10 --json",
                            "The O(d) readout against RLS: the experiment"),
    "drift.json": ("prc-host simulate drift --json", "Drift: re-convergence after a plant change"),
    "warmstart.json": ("prc-host bench warmstart --json",
                       "Warm start after an edge restart (real processes over zenoh)"),
    "warmstart_off_rest.json": (
        "prc-host bench warmstart --reference sine:freq=0.2,min=10,max=50 --json",
        "Warm start, a reference that starts away from the rest angle"),
    "loop_ros2.json": ("prc-edge bench loop --ros2-compare 3 --seconds 20 --json",
                       "The loop with the ROS 2 participant off and on, alternating"),
    "loop_ros2_60s.json": ("prc-edge bench loop --ros2-compare 1 --seconds 60 --json",
                           "The loop with ROS 2 off and on, 60 s each (overruns)"),
    "ros2.json": ("prc-host bench ros2 --seconds 30 --rounds 3 --tries 10 --json",
                  "Driven over ROS 2 against the edge's own protocol"),
    "compile.json": ("NUMBA_CACHE_DIR=results/numba-empty prc-host compile --json",
                     "Compile time per entry point (prc-host compile, an empty numba cache)"),
    "firstrun.json": ("prc-host bench firstrun --json",
                      "First runs: an empty numba cache, and after prc-edge / prc-host compile"),
    "scale.json": ("prc-edge bench scale --seconds 5 --json",
                   "Channels per core: how many actuators one loop keeps on time"),
    "loop_16ch_1khz.json": ("prc-edge bench loop --channels 16 --rate 1000 --seconds 60 "
                            "--floor --json",
                            "16 PRC channels in one loop at 1 kHz, 60 s"),
    "stop_channels.json": ("prc-host bench stop --channels 3 --tries 10 --json",
                           "A host stopped or lost: every channel of a body stops"),
}


def _f(v, spec: str = ".3g") -> str:
    return "-" if v is None else format(v, spec)


def _paper(doc: dict) -> list[str]:
    lines = [f"{doc['seeds']} seeds x {doc['steps']} steps; RMSE of the noise-free output, "
             "mean +- std over seeds; last column: fraction of seeds with |e| > 20 ever.", "",
             "| case | method | RMSE all | RMSE k >= 2000 | median k >= 2000 | abs(e) > 20 "
             "| max abs(e) |", "|---|---|---:|---:|---:|---:|---:|"]
    for case, per in doc["cases"].items():
        for m, r in per.items():
            a, b = r["all"], r["after_2000"]
            lines.append(f"| {case} | {m} | {_f(a['mean'], '.4g')} +- {_f(a['std'], '.2g')} "
                         f"| {_f(b['mean'], '.4g')} +- {_f(b['std'], '.2g')} "
                         f"| {_f(b['median'], '.4g')} | {r['transient_fraction']:.2f} "
                         f"| {_f(r.get('max_abs_error'), '.3g')} |")
    return lines


def _experiment_guard(doc: dict) -> list[str]:
    lines = [f"{doc['seeds']} seed(s); per reference and variant: the worst seed's peak "
             "abs(error) between 1 s and 10 s (deg, the seed and time of it) and the RMSE "
             "after 10 s (deg, mean over seeds). `METHOD` is unguarded, `METHOD+GUARD` "
             "guarded.", "",
             "| reference | variant | worst peak 1-10 s | seed @ s | RMSE after 10 s |",
             "|---|---|---:|---:|---:|"]
    for ref, per in doc["references"].items():
        for v, r in per.items():
            at = (f"{r['peak_1_10s_worst_seed']} @ {r['peak_1_10s_worst_at_s']:.2f}"
                  if "peak_1_10s_worst_seed" in r else "-")
            lines.append(f"| {ref} | {v} | {_f(r.get('peak_1_10s_max'), '.3f')} | {at} "
                         f"| {r['rmse_mean']:.3f} |")
    return lines


def _drift(doc: dict) -> list[str]:
    from prc_control.host.simulate.drift import format_table

    return format_table(doc).splitlines()


def _experiment(doc: dict) -> list[str]:
    refs = doc["references"]
    methods = list(next(iter(refs.values())))
    spread = doc["seeds"] > 1
    lines = [f"{doc['seeds']} seed(s) x {doc['steps']} steps; RMSE of the measured angle "
             f"after 10 s (deg){', mean +- std over seeds' if spread else ''}.", "",
             "| reference | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
    for r, per in refs.items():
        cells = [f"{per[m]['rmse_mean']:.3f}" + (f" +- {per[m]['rmse_std']:.3f}" if spread
                                                 else "") for m in methods]
        lines.append(f"| {r} | " + " | ".join(cells) + " |")
    if "prc_vs_linear_reduction" in doc:
        lines += ["", f"PRC+PD against Linear+PD: mean RMSE reduction "
                      f"{100 * doc['prc_vs_linear_reduction']:.1f} % (the paper: > 37 %)."]
    return lines


#: How close the O(d) readout's RMSE must be to RLS's on every reference (issue 24).
FTF_WITHIN = 0.02


def _experiment_ftf(doc: dict) -> list[str]:
    """prc-ftf against prc (RLS from its own start) and prc+prewindow (RLS on the
    prewindowed regressor, the least squares ftf learns): RMSE and the differences."""
    from prc_control.host.simulate.experiment import PREWINDOW, label
    from prc_control.shared import methods as M

    rls = M.DEFAULT  # prc, with its default readout
    pre, ftf = label(rls, PREWINDOW), M.pair_name(rls, "ftf")
    lines = [f"{doc['seeds']} seeds x {doc['steps']} steps; RMSE of the measured angle after "
             "10 s (deg), mean +- std over seeds. `prc+prewindow` is RLS with the taps from "
             "before its first update zeroed, the problem `prc-ftf` solves; the difference "
             "to `prc` is the start (docs/controller.md). Largest seed: the largest "
             "relative difference of one seed's RMSE to its `prc+prewindow` RMSE.", "",
             "| reference | prc | prc+prewindow | prc-ftf | ftf vs prc | ftf vs prc+prewindow "
             "| largest seed |", "|---|---:|---:|---:|---:|---:|---:|"]
    within = {rls: True, pre: True}
    for ref, per in doc["references"].items():
        f = per[ftf]
        cells, rel = [], {}
        for m in (rls, pre, ftf):
            cells.append(f"{per[m]['rmse_mean']:.3f} +- {per[m]['rmse_std']:.3f}")
        for m in within:
            rel[m] = f["rmse_mean"] / per[m]["rmse_mean"] - 1.0
            within[m] = within[m] and abs(rel[m]) <= FTF_WITHIN
        seed = max(abs(a / b - 1.0) for a, b in zip(f["rmse_seeds"],
                                                    per[pre]["rmse_seeds"],
                                                    strict=True))
        lines.append(f"| {ref} | " + " | ".join(cells) + f" | {100 * rel[rls]:+.2f} % "
                     f"| {100 * rel[pre]:+.2f} % | {seed:.1e} |")
    lines += ["", f"Within 2 % on every reference: against `{rls}` "
              f"{'yes' if within[rls] else 'no'}; against `{pre}` "
              f"{'yes' if within[pre] else 'no'}."]
    return lines


def _cost(doc: dict) -> list[str]:
    lines = ["Every step timed in compiled code, learning active; delta 50, n_u 5.", "",
             "| method | n | median ns | p99 ns | from Python ns | numpy ns | speed-up | "
             "% of 5 ms | state KiB |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in doc["results"]:
        lines.append(f"| {r['method']} | {r['n']} | {r['median_ns']:.0f} | {r['p99_ns']:.0f} "
                     f"| {r['python_median_ns']:.0f} | {r['numpy_median_ns']:.0f} "
                     f"| {r['speedup']:.1f}x | {100 * r['period_fraction']:.3f} "
                     f"| {r['state_bytes'] / 1024:.1f} |")
    return lines + _cost_lookahead(doc)


def _cost_lookahead(doc: dict) -> list[str]:
    """PRC's readouts against the lookahead (``delta_scaling`` of the cost benchmark)."""
    rows = doc.get("delta_scaling") or []
    if not rows:
        return []

    def cell(q: dict, key: str, spec: str) -> str:
        v = q.get(key)
        return "-" if v is None or not math.isfinite(v) else format(v, spec)

    la = doc.get("loadavg") or []
    load = (f"; load average (1 min) {la[0]:.1f} before, {la[3]:.1f} after" if len(la) == 6
            else "")
    lines = ["", "PRC (n_u 5) with each readout against the lookahead delta (d = n_u + "
             "delta): median ns of the same compiled step; growth from the previous (half) "
             "delta. RLS is O(d^2) (4x per doubling in flops), ftf O(d) (2x). The cases "
             "took turns in the same run" + load + ".", "",
             "| delta | prc (RLS) ns | growth | prc-ftf ns | growth | RLS / ftf "
             "| RLS flops | ftf flops |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for q in rows:
        lines.append(f"| {q['delta']} | {cell(q, 'rls_median_ns', '.0f')} "
                     f"| {cell(q, 'rls_growth', '.2f')}x | {cell(q, 'ftf_median_ns', '.0f')} "
                     f"| {cell(q, 'ftf_growth', '.2f')}x | {cell(q, 'rls_over_ftf', '.2f')}x "
                     f"| {q.get('rls_flops', '-')} | {q.get('ftf_flops', '-')} |")
    return [line.replace("| -x", "| -") for line in lines]


def _loop(doc: dict) -> list[str]:
    lat, comp = doc["lateness_us"], doc["compute_us"]
    rows = [("channels, method, rate (Hz)",
             f"{doc.get('channels', 1)}, {doc['method']}, {doc['rate_hz']:g}"),
            ("cycles", doc["cycles"]), ("overruns", doc["overruns"]),
            ("overruns the machine made (descheduled)", doc.get("overruns_descheduled", "-")),
            ("lateness p50 / p99 / p99.9 / max (us)",
             f"{lat['p50']:.1f} / {lat['p99']:.1f} / {lat['p999']:.1f} / {lat['max']:.0f}"),
            ("compute p50 / p99 (us)", f"{comp['p50']:.1f} / {comp['p99']:.1f}"),
            ("RSS (MB)", f"{doc['rss_mb']:.0f}"), ("time to READY (s)", f"{doc['ready_s']:.2f}"),
            ("scheduling", doc.get("scheduling", "-"))]
    floor = doc.get("floor")
    if isinstance(floor, dict):
        p99 = _f(floor.get("lateness_us", {}).get("p99"))
        rows.append(("the machine's floor: overruns, lateness p99 (us)",
                     f"{floor.get('overruns', '-')}, {p99}"))
    return ["| figure | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows]


def _scale(doc: dict) -> list[str]:
    """``prc-edge bench scale``: per controller and rate, the channels that keep time."""
    la = doc.get("loadavg") or [math.nan] * 6
    lines = [f"A run keeps time with p99 lateness <= {doc['lateness_limit_us']:g} us and no "
             f"overrun of its own in {doc['seconds']:g} s (an overrun whose cycle woke more "
             f"than half a period late, or took over 4x a typical cycle, is the machine's: "
             f"counted apart, in brackets); the "
             f"count doubles from 1 until a run does "
             f"not, then the boundary is bisected (at most 64 channels, a loop's limit). "
             f"Compute is the whole cycle's (every channel's read, step and write); the "
             f"simulated plants' time is the plant column. One core "
             f"(SCHED_FIFO where permitted); load average (1 min) {la[0]:.1f} before, "
             f"{la[3]:.1f} after.", "",
             "| controller | rate (Hz) | channels that keep time | their overruns (the "
             "machine's) | first late | compute p50 per channel (us) | plant p50 per "
             "channel (us) | at the first late: p99 lateness (us), overruns |",
             "|---|---:|---:|---|---:|---:|---:|---|"]
    for c in doc["cases"]:
        runs = {r["channels"]: r for r in c["runs"]}
        top = runs.get(c["keeps_time"]) or c["runs"][0]
        n = max(top["channels"], 1)
        late = runs.get(c["first_late"])
        late_text = ("-" if late is None else
                     f"{late['lateness_p99_us']:.1f}, {late['overruns']} "
                     f"({late.get('overruns_descheduled', 0)})")
        kept = (f"{top['overruns']} ({top.get('overruns_descheduled', 0)})"
                 if c["keeps_time"] else "-")
        lines.append(f"| {c['case']} | {c['rate_hz']:g} | {c['keeps_time']} | {kept} | "
                     f"{c['first_late'] if c['first_late'] is not None else '-'} | "
                     f"{top['compute_p50_us'] / n:.1f} | {top['plant_p50_us'] / n:.1f} | "
                     f"{late_text} |")
    return lines


def _latency(doc: dict) -> list[str]:
    lines = [f"{doc['samples']} samples at {doc['rate_hz']:g} Hz.", "",
             "| path | p50 ms | p99 ms | max ms |", "|---|---:|---:|---:|"]
    for key, name in (("inbound_ms", "put -> taken by the loop"),
                      ("outbound_ms", "cycle start -> telemetry at the host"),
                      ("reference_to_effect_ms", "reference to effect")):
        s = doc[key]
        lines.append(f"| {name} | {s['p50']:.2f} | {s['p99']:.2f} | {s['max']:.2f} |")
    return lines


def _compile(doc: dict) -> list[str]:
    """The report of ``prc-host compile --json`` on an empty cache."""
    tool = doc.get("tool", "prc-host")
    lines = [f"`{tool} compile`: {len(doc['groups'])} groups on {doc['jobs']} "
             f"processes, {doc['wall_s']:.1f} s in all; per group:", "",
             "| group | wall s | CPU s | compiling s |", "|---|---:|---:|---:|"]
    lines += [f"| {g['name']} | {g['wall_s']:.1f} | {_f(g.get('cpu_s'), '.1f')} "
              f"| {g['compile_s']:.1f} |" for g in doc["groups"]]
    lines += ["", "Per entry point: the seconds of its own compiles, the callees compiled "
              "inside them included (0: compiled only as a callee, its time counted in its "
              "caller's):", "",
              "| entry point | group | signatures | compile s |", "|---|---|---:|---:|"]
    lines += [f"| `{e['entry_point']}` | {e['group'] or '-'} | {e['signatures']} "
              f"| {e['compile_s']:.2f} |"
              for e in sorted(doc["entry_points"], key=lambda e: -e["compile_s"])]
    if doc["missing"]:
        lines += ["", "Not compiled by any group: " + ", ".join(doc["missing"]) + "."]
    return lines


def _firstrun(doc: dict) -> list[str]:
    lines = [f"Load average before / after (1, 5, 15 min): {doc['loadavg']}; "
             f"{doc['cpus']} CPUs. `prc-edge run`: seconds to READY; otherwise wall seconds.",
             "", "| command | empty cache | compile | after compile |",
             "|---|---:|---:|---:|"]
    for row in doc["cases"]:
        def figure(r):
            return r["ready_s"] if r["ready_s"] is not None else r["wall_s"]
        lines.append(f"| `{row['cold']['command']}` | {figure(row['cold']):.1f} "
                     f"| `{row['compile']['command']}` {row['compile']['wall_s']:.1f} "
                     f"| {figure(row['warm']):.1f} |")
    for row in doc["cases"]:
        lines += [""] + _compile(row["compile"]["report"])
    return lines


def _warmstart(doc: dict) -> list[str]:
    before = doc["before_last_10s_rmse_deg"]
    lines = [f"Reference `{doc['reference']}`; {doc['learn_s']:g} s of learning, then a "
             f"restart; RMSE (deg) of 10 s windows, ratio to the last 10 s before the "
             f"restart (target <= {doc['target_ratio_max']:g}).", "",
             "| window | RMSE deg | ratio |", "|---|---:|---:|"]
    for key, name in (("before_last_10s_rmse_deg", "last 10 s before the restart"),
                      ("warm_first_10s_rmse_deg", "first 10 s after the restart (warm)"),
                      ("no_restart_first_10s_rmse_deg",
                       "first 10 s of a stop and start without a restart"),
                      ("cold_first_10s_rmse_deg", "first 10 s of a cold start"),
                      ("two_runs_first_10s_rmse_deg",
                       "first 10 s of the second of two runs in one process")):
        if key in doc:  # the two-runs row since issue 27
            lines.append(f"| {name} | {doc[key]:.3f} | {doc[key] / before:.2f} |")
    lines += ["", "Warm start, RMSE of each of its first 10 s (deg): "
              + ", ".join(f"{v:.2f}" for v in doc["warm_rmse_by_s_deg"]) + "."]
    if "two_runs_first_10s_rmse_deg" in doc:
        lines += ["", f"Second of two runs in one process against the first 10 s after the "
                      f"restart: ratio {doc['ratio_two_runs_to_warm_first']:.3f} (target "
                      f"within {100 * doc['two_runs_target_tolerance']:g} %)."]
    return lines


def _load(doc: dict) -> str:
    """The machine's load while measuring, when the benchmark recorded it."""
    if "load_avg_1min" not in doc:
        return ""
    a, b = doc["load_avg_1min"][0], doc["load_avg_1min"][-1]
    return f" Load average (1 min) {a:.1f} at the start, {b:.1f} at the end, {doc['cpus']} CPUs."


def _loop_ros2(doc: dict) -> list[str]:
    s = doc["summary"]
    lines = [f"{doc['rounds']} rounds of {doc['seconds']:g} s per side, alternating; medians "
             f"of the rounds (target: on within 10 % of off, no added overruns)."
             + _load(doc), "",
             "| figure | ROS 2 off | ROS 2 on | on / off |", "|---|---:|---:|---:|"]
    for key, name in (("compute_p50_us", "compute p50 (us)"),
                      ("lateness_p99_us", "lateness p99 (us)")):
        lines.append(f"| {name} | {s[key]['off']:.1f} | {s[key]['on']:.1f} "
                     f"| {s[key]['on_over_off']:.2f} |")
    lines.append(f"| overruns (all rounds) | {s['overruns']['off']} | {s['overruns']['on']} "
                 f"| |")
    lines += ["", "Each round (off, then on): compute p50 / lateness p99 (us) / overruns.", "",
              "| round | ROS 2 off | ROS 2 on |", "|---:|---|---|"]
    for i, (a, b) in enumerate(zip(doc["off"], doc["on"], strict=True), 1):
        lines.append(f"| {i} | {_round(a)} | {_round(b)} |")
    slices = [r["ros2_slice_us"] for r in doc["on"] if "ros2_slice_us" in r]
    if slices:
        deferred = sum(r["ros2_slices_deferred"] for r in doc["on"])
        lines += ["", "The participant's slices (one message encoded and put, us), per round "
                  "p50 / p99 / max: " + "; ".join(f"{x['p50']:.0f} / {x['p99']:.0f} / "
                                                  f"{x['max']:.0f}" for x in slices)
                  + f". Waits for the loop's idle time before a slice: {deferred}."]
    return lines


def _round(r: dict) -> str:
    return f"{r['compute_p50_us']:.1f} / {r['lateness_p99_us']:.1f} / {r['overruns']}"


def _ros2(doc: dict) -> list[str]:
    med, p50 = doc["rmse_deg_median"], doc["stop_p50_ms"]
    return [f"Reference `{doc['reference']}`, {doc['seconds']:g} s runs from a fresh "
            f"controller; trajectory points every {doc['trajectory_point_every_s']:g} s "
            f"(targets: RMSE within 5 %, stop p50 within 20 ms)." + _load(doc), "",
            "| figure | protocol (msgpack) | ROS 2 | ROS 2 vs protocol |",
            "|---|---:|---:|---:|",
            f"| tracking RMSE (deg) | {med['msgpack']:.3f} | {med['ros2']:.3f} "
            f"| x {doc['rmse_ros2_over_msgpack']:.3f} |",
            f"| stop time p50 (ms), `stop` vs Trigger `stop` | {p50['msgpack']:.1f} "
            f"| {p50['ros2']:.1f} | {doc['stop_p50_ros2_minus_msgpack_ms']:+.1f} ms |"]


def _stop(doc: dict) -> list[str]:
    lines = [f"An edge of {doc.get('channels', 1)} simulated channels at "
             f"{doc['rate_hz']:g} Hz, {doc['tries']} tries per way; the time from the "
             f"signal to the last channel's first row not RUNNING (the edge's clock)."
             + _load(doc), "",
             "| way | stopped | in one cycle | p50 (ms) | max (ms) | end state, fault |",
             "|---|---:|---:|---:|---:|---|"]
    for way, w in doc["ways"].items():
        lines.append(f"| {way} | {w['stopped']} | {w.get('same_cycle', '-')} "
                     f"| {_f(w['p50_ms'], '.1f')} | {_f(w['max_ms'], '.1f')} "
                     f"| {', '.join(w['states'])}, {', '.join(w['faults'])} |")
    return lines


RENDER = {"paper.json": _paper, "experiment.json": _experiment, "cost.json": _cost,
          "loop.json": _loop, "latency.json": _latency, "paper_guard.json": _paper,
          "experiment_guard.json": _experiment_guard, "drift.json": _drift,
          "experiment_ftf.json": _experiment_ftf,
          "warmstart.json": _warmstart,
          "warmstart_off_rest.json": _warmstart, "loop_ros2.json": _loop_ros2,
          "loop_ros2_60s.json": _loop_ros2, "ros2.json": _ros2, "compile.json": _compile,
          "firstrun.json": _firstrun, "scale.json": _scale, "loop_16ch_1khz.json": _loop,
          "stop_channels.json": _stop}


def sections_of(text: str) -> dict[str, list[str]]:
    """The ``## title`` sections of a results document: title -> its lines (no heading)."""
    out: dict[str, list[str]] = {}
    title = None
    for line in text.splitlines():
        if line.startswith("## "):
            title = line[3:]
            out[title] = []
        elif title is not None:
            out[title].append(line)
    for lines in out.values():
        while lines and not lines[-1]:
            lines.pop()
    return out


def render(folder: Path, keep: dict[str, list[str]] | None = None) -> str:
    """The whole ``docs/results.md`` from the JSON files in ``folder``; a section whose
    file is missing is taken from ``keep`` (an earlier document's sections) when it has it,
    its own stamp line with it."""
    stamp = (f"Generated by `prc-host results {folder}` on {datetime.now(UTC):%Y-%m-%d %H:%M} "
             f"UTC; prc-control {version()}; {platform.node()}, {platform.machine()}, "
             f"{os.cpu_count()} CPUs, {platform.processor() or platform.system()}.")
    out = ["# Results", "", stamp, "",
           "Regenerate with `make results` (runs every benchmark into `results/`, then this "
           "command); timed figures depend on the machine and its load at the time.", ""]
    for name, (command, title) in SOURCES.items():
        path = folder / name
        out += [f"## {title}", ""]
        if not path.exists():
            if keep and keep.get(title) and not keep[title][-1].startswith("(not measured"):
                kept = list(keep[title])
                while kept and not kept[0]:
                    kept.pop(0)
                out += kept + [""]
                continue
            out += [f"(not measured: `{path}` is missing; `{command} {path}` writes it)", ""]
            continue
        stamp_file = datetime.fromtimestamp(path.stat().st_mtime, UTC)
        out += [f"`{command} {path}`, {stamp_file:%Y-%m-%d %H:%M} UTC.", ""]
        out += RENDER[name](json.loads(path.read_text())) + [""]
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    folder = Path(args.folder)
    if not folder.is_dir():
        raise SystemExit(f"prc-host results: {folder}: not a folder of benchmark JSON files")
    keep = None
    if args.keep:
        if not args.out or not Path(args.out).exists():
            raise SystemExit("prc-host results: --keep needs --out FILE.md, an existing "
                             "results document")
        keep = sections_of(Path(args.out).read_text())
    try:
        text = render(folder, keep)
    except (KeyError, TypeError, ValueError) as exc:
        raise SystemExit(f"prc-host results: a file in {folder} is not the JSON its "
                         f"benchmark writes ({type(exc).__name__}: {exc})") from None
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text)
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("results", help="docs/results.md from the benchmarks' JSON files",
                       description=__doc__ + "\nFiles read from FOLDER: "
                       + ", ".join(SOURCES) + ".",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", metavar="FOLDER", help="where the benchmark JSON files are")
    p.add_argument("--out", metavar="FILE.md", help="write here (default: print)")
    p.add_argument("--keep", action="store_true",
                   help="keep --out's sections whose JSON file is not in FOLDER (each with "
                        "its own stamp line): update some sections, keep the others")
    p.set_defaults(func=run)
