"""The paper's experiment over zenoh against a running edge (``prc-host experiment``).

For each reference and method: switch the edge's method, arm, stream the reference by
sample index ahead of the edge's consumption, start, record the telemetry, and when the
reference has run out (the edge stops and vents by itself) disarm and let the actuator
settle. RMSE of the measured angle after the first 10 s, as ``simulate experiment``.
"""

from __future__ import annotations

import time

import numpy as np

from prc_control.host.net import common as C
from prc_control.host.net.client import CommandFailed, EdgeClient
from prc_control.host.simulate import experiment as ex
from prc_control.shared import protocol as P
from prc_control.shared.references import windowed  # noqa: F401 - same hold-last rule as the edge

SETTLE_S = 3.0  # simulated seconds vented between runs


class TelemetryCollector:
    """Telemetry of one device from a zenoh FIFO channel, drained by the caller."""

    def __init__(self, session, key: str) -> None:
        import zenoh

        self.sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(100_000))
        self.chunks: list[np.ndarray] = []
        self.fields: list[str] = []
        self.last_seq = -1
        self.lost = 0

    def drain(self) -> None:
        while True:
            sample = self.sub.try_recv()
            if sample is None:
                return
            seq, fields, rows = P.decode_telemetry(sample.payload.to_bytes())
            if self.last_seq >= 0 and seq != self.last_seq + 1:
                self.lost += max(0, seq - self.last_seq - 1)
            self.last_seq = seq
            self.fields = fields
            self.chunks.append(rows.copy())

    def take(self) -> np.ndarray:
        self.drain()
        rows = np.concatenate(self.chunks) if self.chunks else np.zeros((0, len(self.fields)))
        self.chunks = []
        return rows

    def close(self) -> None:
        self.sub.undeclare()


def _ready(client: EdgeClient) -> None:
    """Bring the edge to VENTED (disarm, or reset a latched fault) before a run."""
    st = client.command("status")
    if st["state"] == "FAULT":
        raise CommandFailed(f"edge is in FAULT ({st['fault']}: {st['fault_detail']}); "
                            f"reset it deliberately (prc-host send --reset) and retry")
    if st["state"] == "RUNNING":
        client.command("stop")
    if st["state"] in ("RUNNING", "ARMED"):
        client.command("disarm")


def run_one(client: EdgeClient, tel: TelemetryCollector, method: str, ref: np.ndarray,
            time_scale: float, progress=None, kp: float = 1e-2, kd: float = 1e-4,
            reference_name: str = "", channels: dict | None = None) -> dict:
    """One run with the PD gains ``kp`` (kPa/deg) and ``kd`` (kPa s/deg); return its
    telemetry rows (RUNNING cycles) and RMSE after 10 s. A run annotation names it
    ``<device>/<reference_name>/<method>``.

    ``channels`` (a multi-channel edge: ``{name: (kp, kd)}`` in index order) runs every
    channel at once, each with its gains; the result then has each channel's RMSE and
    steps under ``channels`` and their mean under ``rmse``."""
    _ready(client)
    if channels:
        for name, (ch_kp, ch_kd) in channels.items():
            client.command("set_method", method=method, kp=ch_kp, kd=ch_kd, channel=name)
    else:
        client.command("set_method", method=method, kp=kp, kd=kd)
    time.sleep(SETTLE_S / time_scale)
    armed = client.command("arm", fresh=True)  # every run learns from zero, as the paper's
    before = client.command("status")
    # A run annotation for recorders (docs/protocol.md 6.2): which segment this is.
    run_id = f"{client.keys.device}/{reference_name or 'reference'}/{method}"
    client.session.put(client.keys.annotation, P.encode_annotation(
        run_id, method, reference_name, cycle=int(armed.get("cycle", 0))))
    tel.take()  # discard what came before this run
    client.send_reference(0, ref[:2000], end=ref.shape[0])
    client.command("start")

    def on_progress(consumed, n, st):
        tel.drain()
        if progress:
            progress(consumed, n)
        if st["state"] == "FAULT":
            from prc_control.host.net.motion import grown_rejections

            raise CommandFailed(f"{method}: edge faulted during the run: {st['fault']}: "
                                f"{st['fault_detail']}{grown_rejections(before, st)}; "
                                f"clear it with `prc-host reset {client.keys.device}`")

    client.stream(ref, chunk=400, ahead=4000, on_progress=on_progress)
    time.sleep(0.2)
    rows = tel.take()
    client.command("disarm")
    f = {name: i for i, name in enumerate(tel.fields)}
    run = rows[rows[:, f["state"]] == 2]  # RUNNING
    if not channels:
        return {"rows": run, "fields": tel.fields, **score(run, f)}
    split = C.by_channel(run, tel.fields)
    per = {name: {**score(split.get(i, run[:0]), f), "rows": split.get(i, run[:0])}
           for i, name in enumerate(channels)}
    return {"rows": per[next(iter(per))]["rows"], "fields": tel.fields, "channels": per,
            "rmse": float(np.mean([c["rmse"] for c in per.values()])),
            "steps": min(c["steps"] for c in per.values())}


def trace(run: np.ndarray, f: dict, n: int) -> np.ndarray:
    """The measured angle (deg) of one channel's RUNNING rows by reference step (NaN where
    no row is)."""
    angle = np.full(n, np.nan)
    idx = run[:, f["ref_index"]].astype(int) - 1
    ok = (idx >= 0) & (idx < n)
    angle[idx[ok]] = run[ok, f["angle_deg"]]
    return angle


def score(run: np.ndarray, f: dict) -> dict:
    """RMSE of the measured angle after 10 s (deg) and the steps of one channel's
    RUNNING rows (``f``: column of each field)."""
    # ref_index counts steps taken, so the row of step k carries k + 1.
    step = run[:, f["ref_index"]] - 1
    late = run[step >= int(round(ex.SKIP_S / ex.PERIOD_S))]
    err = late[:, f["angle_deg"]] - late[:, f["ref_deg"]]
    return {"rmse": float(np.sqrt(np.mean(err * err))),
            "steps": int(step.max() + 1) if len(step) else 0}


def run_experiment(client: EdgeClient, session, references: list[str], methods: list[str],
                   duration_s: float = ex.DURATION_S, progress: bool = True,
                   kp: float | None = None, kd: float | None = None) -> dict:
    """Every (reference, method) over the network; the result has the shape of
    ``host.simulate.experiment.run_experiment`` (one seed: the edge's) plus its
    ``provenance``. The PD gains are ``kp``/``kd``, by default the device's own."""
    import sys

    from prc_control.host.net.provenance import provenance

    origin = provenance(client)
    gains = channel_gains(origin, kp, kd)  # None for a one-channel edge
    kp = origin["config"]["controller"]["kp"] if kp is None else kp
    kd = origin["config"]["controller"]["kd"] if kd is None else kd

    t0 = time.perf_counter()
    st = client.command("status")
    time_scale = float(st.get("time_scale", 1.0))
    n = int(round(duration_s / ex.PERIOD_S))
    tel = TelemetryCollector(session, client.keys.telemetry)
    table: dict = {}
    traces: dict = {}
    per_channel: dict = {}  # a device of several channels: each channel's traces
    refs = {r: ex.REFERENCES[r].make(n) for r in references}
    from prc_control.host.net.motion import check_reference

    for r, samples in refs.items():  # every run's reference, before any moves
        check_reference(client, samples, f"prc-host experiment: {r}")
    total = len(references) * len(methods)
    done = 0
    tty = sys.stderr.isatty()
    try:
        _runs_note(total, duration_s, time_scale)
        for r in references:
            table[r], traces[r] = {}, {}
            for m in methods:
                def show(consumed, n_all, r=r, m=m, done=done):
                    if progress and tty:
                        sys.stderr.write(f"\r[experiment] run {done + 1}/{total} {r}/{m}: "
                                         f"{consumed}/{n_all} samples   ")
                        sys.stderr.flush()
                out = run_one(client, tel, m, refs[r], time_scale, show, kp, kd, r, gains)
                done += 1
                if progress and not tty:
                    print(f"[experiment] run {done}/{total} {r}/{m}: RMSE {out['rmse']:.3f} deg "
                          f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)
                table[r][m] = {"rmse_mean": out["rmse"], "rmse_std": 0.0,
                               "rmse_seeds": [out["rmse"]], "steps": out["steps"]}
                if gains:  # each channel is a plant of its own seed: like seeds
                    per = [c["rmse"] for c in out["channels"].values()]
                    table[r][m].update(rmse_std=float(np.std(per)), rmse_seeds=per,
                                       channels={n: {"rmse": c["rmse"], "steps": c["steps"]}
                                                 for n, c in out["channels"].items()})
                f = {name: i for i, name in enumerate(out["fields"])}
                traces[r][m] = (trace(out["rows"], f, n), np.zeros(n))
                for name, c in out.get("channels", {}).items():
                    per_channel.setdefault(name, {}).setdefault(r, {})[m] = (
                        trace(c["rows"], f, n), np.zeros(n))
        if progress and tty:
            sys.stderr.write("\n")
    except KeyboardInterrupt:
        print(f"[experiment] {not_restored(client, origin)}", file=sys.stderr, flush=True)
        raise
    except Exception:
        print(f"[experiment] {restore(client, origin)}", file=sys.stderr, flush=True)
        raise
    finally:
        lost = tel.lost
        tel.close()
    print(f"[experiment] {restore(client, origin)}", file=sys.stderr, flush=True)
    result = {"references": table, "seeds": 1, "steps": n, "workers": 1,
              "traces": traces, "reference_arrays": refs, "telemetry_lost": lost,
              "device": client.keys.device, "provenance": {**origin, "kp": kp, "kd": kd}}
    if gains:
        result["channels"] = list(gains)
        result["channel_traces"] = per_channel
    if "prc" in methods and "linear" in methods:
        result["prc_vs_linear_reduction"] = ex.prc_vs_linear_reduction(table)
    result["wall_s"] = time.perf_counter() - t0
    return result


def format_channels(result: dict) -> str:
    """Each channel's RMSE (deg) per reference and method: the table of a multi-channel
    device ("" for a device of one channel)."""
    names = result.get("channels")
    if not names:
        return ""
    width = max(9, *(len(n) + 2 for n in names))
    lines = [f"per channel: RMSE of the measured angle after {ex.SKIP_S:g} s (deg)",
             f"{'reference':<12}{'method':<8}" + "".join(f"{n:>{width}}" for n in names)]
    for r, per in result["references"].items():
        for m, cell in per.items():
            lines.append(f"{r:<12}{m:<8}" + "".join(
                f"{cell['channels'][n]['rmse']:>{width}.3f}" for n in names))
    return "\n".join(lines)


def run_wall_s(duration_s: float, time_scale: float) -> float:
    """Wall seconds of one run: its reference and the vented settling before it."""
    return (duration_s + SETTLE_S) / time_scale


def _runs_note(total: int, duration_s: float, time_scale: float) -> None:
    import sys

    minutes = total * run_wall_s(duration_s, time_scale) / 60.0
    print(f"[experiment] {total} runs of {duration_s:g} s (time scale {time_scale:g}): "
          f"about {minutes:.1f} min", file=sys.stderr, flush=True)


def channel_gains(origin: dict, kp: float | None, kd: float | None) -> dict | None:
    """``{channel: (kp, kd)}`` of a multi-channel device (its provenance), in index
    order: each channel's own gains where ``kp`` / ``kd`` is None; None for a device
    of one channel."""
    channels = origin.get("channels") or []
    if len(channels) < 2:
        return None
    return {c["name"]: (float(c["kp"]) if kp is None else kp,
                        float(c["kd"]) if kd is None else kd) for c in channels}


def _configured(origin: dict) -> tuple[str, float, float]:
    """The method and gains the device had before the experiment (its provenance)."""
    return origin["method"], float(origin["kp"]), float(origin["kd"])


def _before(origin: dict) -> dict:
    """``{channel or None: (method, kp, kd)}`` the device had before the experiment."""
    channels = origin.get("channels") or []
    if len(channels) < 2:
        return {None: _configured(origin)}
    return {c["name"]: (c["method"], float(c["kp"]), float(c["kd"])) for c in channels}


def restore(client: EdgeClient, origin: dict) -> str:
    """Put the device back on the method and gains it had before the experiment (vented,
    disarmed; each channel on its own); one line saying what was done, or that it was
    not and how to do it."""
    device = client.keys.device
    try:
        _ready(client)
        st = client.command("status")
        now = {c["name"]: c for c in st.get("channels") or ()}
        changed = False
        for channel, (method, kp, kd) in _before(origin).items():
            cur = now.get(channel, st)
            if (cur["method"], float(cur["kp"]), float(cur["kd"])) == (method, kp, kd):
                continue
            extra = {"channel": channel} if channel is not None else {}
            client.command("set_method", timeout_s=60.0, method=method, kp=kp, kd=kd, **extra)
            changed = True
    except CommandFailed as exc:
        return f"{exc}; {not_restored(client, origin)}"
    return f"{device} {'restored to' if changed else 'is on'} {_said(origin)}, as before the " \
           f"experiment"


def _said(origin: dict) -> str:
    before = _before(origin)
    return "; ".join((f"{c}: " if c is not None else "") + f"{m} kp={kp:g} kd={kd:g}"
                     for c, (m, kp, kd) in before.items())


def not_restored(client: EdgeClient, origin: dict) -> str:
    device = client.keys.device
    cmds = [f"prc-host method {m} {device} --kp {kp:g} --kd {kd:g}"
            + (f" --channel {c}" if c is not None else "")
            for c, (m, kp, kd) in _before(origin).items()]
    return (f"{device} was NOT restored to the method and gains it had before: "
            + "; ".join(f"`{c}`" for c in cmds))
