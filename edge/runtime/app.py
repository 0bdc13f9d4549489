"""The edge daemon: builds the loop from a configuration and runs it with a lifecycle.

Start-up order (each step before the next for a measured reason): load and check the configuration,
build and configure the hardware, compile/warm every kernel, start the helper threads
(recorder, event printer), then raise the control thread (SCHED_FIFO, affinity,
mlockall, gc.freeze), activate the hardware (outputs at the safe value), send READY=1,
and run. On SIGTERM/SIGINT, a fault or the end of a local reference: vent, deactivate,
close, send STOPPING=1, exit 0.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
from pathlib import Path

from prc_control.edge.control.controller import Controller, ControllerConfig
from prc_control.edge.hardware import HardwareError, OutputStage, make_channel_hardware
from prc_control.edge.hardware.sim import couple_body
from prc_control.edge.runtime.channels import channel_specs
from prc_control.edge.runtime.commands import Commands, admit_at_start, controller_config
from prc_control.edge.runtime.loop import ControlLoop
from prc_control.edge.runtime.reference_buffer import ReferenceBuffer, parse_local_source
from prc_control.edge.runtime.rt import scheduling_policy, setup_realtime
from prc_control.edge.runtime.sdnotify import Notifier
from prc_control.edge.runtime.supervisor import State, Supervisor
from prc_control.edge.runtime.telemetry import Recorder, TelemetryRing
from prc_control.shared import compile_watch


def process_age_s() -> float:
    """Seconds since this process started (from /proc), for the READY time."""
    try:
        import os

        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return uptime - ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def _warm_output_stage(stage: OutputStage) -> None:
    """Compile or load the output stage's kernels (PI tick, calibration) on scratch state."""
    import numpy as np

    from prc_control.edge.hardware.base import ALL_READINGS, apply_calibration
    from prc_control.edge.hardware.pressure_loop import stage_tick

    scratch = stage.copy()
    scratch.set(10.0, 10.0, False)
    stage_tick(scratch.prm, scratch.st, np.zeros(2), np.zeros(2))
    apply_calibration(np.ones((4, 2)), np.zeros(4), ALL_READINGS)


class EventPrinter(threading.Thread):
    """Prints the loop's events (faults, run ends) to stderr, off the loop's thread."""

    def __init__(self, loop: ControlLoop, stream=sys.stderr) -> None:
        super().__init__(name="event-printer", daemon=True)
        self.loop, self.stream = loop, stream
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.wait(0.1):
            self.flush()
        self.flush()

    def flush(self) -> None:
        events = self.loop.events
        while events:
            print(f"prc-edge: {events.popleft()}", file=self.stream, flush=True)

    def close(self) -> None:
        self._halt.set()
        self.join(timeout=5.0)


class EdgeApp:
    """One edge process. ``run()`` returns the process exit code."""

    def __init__(self, cfg: dict, reference: str | None = None, record: str | None = None,
                 seconds: float | None = None, log=None) -> None:
        self.cfg = cfg
        self.log = log or (lambda msg: print(f"prc-edge: {msg}", file=sys.stderr, flush=True))
        self.period_s = 1.0 / cfg["loop"]["rate_hz"]
        self.seconds = seconds
        self.commands: Commands | None = None
        specs = channel_specs(cfg)
        hardware = make_channel_hardware(cfg, [(s.name, s.cfg) for s in specs],
                                         self.period_s)
        self.hw = hardware[0]
        simulated = cfg["hardware"]["backend"] == "sim" or getattr(self.hw, "simulated", False)
        ts = cfg["hardware"]["sim"]["time_scale"] if simulated else 1.0
        self.time_scale = ts
        # A controller for local runs and tests; over zenoh, Commands builds them off the
        # loop's thread from the running one's configuration (``RunningController``).
        first = controller_config(specs[0].cfg)
        # ring_records rows in all (a channel's row each cycle): with several channels, at
        # least 4 s of every channel's rows, the recorder's and the publisher's margin.
        ring = TelemetryRing(max(cfg["telemetry"]["ring_records"],
                                 int(4 * cfg["loop"]["rate_hz"]) * len(specs)))
        self.loop = ControlLoop(specs[0].cfg, self.hw, lambda: Controller(first),
                                self._supervisor(specs[0].cfg), self._buffer(cfg), ring, ts,
                                specs[0].name, specs[0].group)
        # The loop's first controller comes from the file; each later one (a local run's
        # arm) from the running one's configuration.
        self.loop.make_controller = self._next_controller
        for spec, hw in zip(specs[1:], hardware[1:], strict=True):
            ctrl_cfg = controller_config(spec.cfg)
            ch = self.loop.add_channel(spec.cfg, hw,
                                       lambda c=ctrl_cfg: Controller(c),
                                       self._supervisor(spec.cfg), self._buffer(cfg),
                                       spec.name, spec.group)
            ch.make_controller = lambda ch=ch: Controller(ch.ctrl.config)
        self.hardware = [ch.hw for ch in self.loop.channels]
        couple_body(self.loop.channels)  # a shared simulated body, if configured
        spec = reference if reference is not None else cfg["reference"]["source"]
        for ch in self.loop.channels:
            ch.source = parse_local_source(spec, self.period_s) if spec else None
        self.record_path = record if record is not None else cfg["telemetry"]["record"]
        self.recorder: Recorder | None = None
        self.printer = EventPrinter(self.loop)
        self.notifier = Notifier()
        self.bridge = None
        if cfg["zenoh"]["enabled"]:
            from prc_control.edge.runtime.bridge import ZenohBridge

            self.commands = Commands(cfg, self.loop, self.hw, lambda: self.bridge.status(),
                                     self.log)
            self.bridge = ZenohBridge(cfg, self.loop, self.commands, ts)
            if cfg["ros2"]["enabled"]:
                from prc_control.edge.runtime.ros2 import Ros2Participant

                self.bridge.ros = Ros2Participant(cfg, self.bridge)
        self.ready_s = math.nan
        self.warnings: list[str] = []
        self._scratch: ControlLoop | None = None  # warm_up's scratch loop, then the shadow

    def _supervisor(self, cfg: dict) -> Supervisor:
        return Supervisor(cfg["supervisor"], self.period_s,
                          cfg["loop"]["max_consecutive_overruns"])

    @staticmethod
    def _buffer(cfg: dict) -> ReferenceBuffer:
        return ReferenceBuffer(cfg["reference"]["buffer_samples"])

    @property
    def ctrl_config(self) -> ControllerConfig:
        """The running controller's configuration (the one copy, ``RunningController``)."""
        return self.loop.ctrl.config

    def _next_controller(self) -> Controller:
        return Controller(self.ctrl_config)

    def _on_signal(self, signum, _frame) -> None:
        self.loop.stop_requested = True
        self.stop_signal = signal.Signals(signum).name

    def warm_up(self) -> None:
        """Compile or load every kernel before READY, off the real hardware: the loop's
        cycle on a scratch loop (simulated plant, never the device), which then serves as
        the shadow loop when prewarm is on."""
        from prc_control.edge.control.rls import rls_trace
        from prc_control.edge.runtime.clock import spin_until
        from prc_control.edge.runtime.control_cycle import max_abs
        from prc_control.shared import protocol as P

        max_abs(self.loop.window)  # for the divergence message
        rls_trace(self.loop.ctrl.arrays["P"], self.loop.ctrl.arrays["hp"])  # for status
        # A reference chunk as the bridge decodes it (a read-only view of the message):
        # a type of its own for the compiled store, compiled here and not at the first put.
        chunk = P.decode_reference(P.encode_reference(0, [0.0]))
        ReferenceBuffer(8).put(chunk.start, chunk.samples)
        spin_until(0)
        _warm_output_stage(self.hw.stage)
        warning = admit_at_start(self.loop.ctrl, self.loop.wall_period_s)
        if warning:
            self.log(f"warning: {warning}")
        self._scratch = self._scratch_loop(TelemetryRing(256))
        for _ in range(self.ctrl_config.lookahead + 10):
            self._scratch.cycle()

    def run(self) -> int:
        self.stop_signal = ""
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        for hw in self.hardware:
            hw.configure()
        try:
            self.warm_up()
            if self.record_path:
                self.recorder = Recorder(self.loop.tel, self.record_path)
                self.recorder.start()
            self.printer.start()
            if self.bridge is not None:
                self.bridge.open()  # zenoh's threads start before the loop raises itself
                if self.bridge.ros is not None:
                    self.bridge.ros.open()
                if self.cfg["zenoh"]["wake_on_reference"]:
                    self.loop.waiter = self.bridge.wait
            loop_cfg = self.cfg["loop"]
            if loop_cfg["realtime"]:
                self.warnings = setup_realtime(loop_cfg["priority"], loop_cfg["cpu"],
                                               loop_cfg["lock_memory"],
                                               loop_cfg["cpu_latency_us"])
                for w in self.warnings:
                    self.log(f"warning: {w}")
            for hw in self.hardware:
                hw.activate()
            if loop_cfg["prewarm"]:
                self.loop.enable_prewarm(self._scratch)
                self.loop.prewarm_lead_s = loop_cfg["prewarm_lead_us"] * 1e-6
            if self.loop.source is not None:
                self.loop.arm()
                self.loop.start()
                self.loop.exit_when_done = True
            compile_watch.uninstall()  # everything is compiled: no stderr from the loop
            self.ready_s = process_age_s()
            self._install_watchdog()
            self.notifier.ready(self.status_text())
            self.log(f"ready in {self.ready_s:.2f} s: {self.cfg['device']['name']}, "
                     f"{self.hw.name} hardware ({self.hw.stage.describe()}), "
                     f"{self.ctrl_config.method}, "
                     + (f"{len(self.hardware)} channels, " if len(self.hardware) > 1 else "")
                     + f"{self.cfg['loop']['rate_hz']:g} Hz, {scheduling_policy()}, "
                     f"{self.endpoint_text()}, state {self.loop.sup.state.name}")
            max_cycles = None
            if self.seconds is not None:
                max_cycles = int(round(self.seconds / self.period_s))
            self.loop.run(max_cycles)
        finally:
            self.shutdown()
        return 0

    def endpoint_text(self) -> str:
        """Where host tools reach this edge (``--connect``), for the ready line."""
        from prc_control.shared.zenoh_config import DEFAULT_EDGE_ENDPOINT

        z = self.cfg["zenoh"]
        if not z["enabled"]:
            return "zenoh off"
        listen = z["listen"] or ([] if z["config_file"] else [DEFAULT_EDGE_ENDPOINT])
        parts = ([f"listening on {', '.join(listen)}"] if listen else []) + (
            [f"connecting to {', '.join(z['connect'])}"] if z["connect"] else [])
        where = "; ".join(parts) or f"endpoints of {z['config_file']}"
        return f"zenoh {where} (prefix {z['prefix']})"

    def _scratch_loop(self, ring: TelemetryRing) -> ControlLoop:
        """A running loop on its own simulated hardware, for compiling and cache warming."""
        import copy

        from prc_control.edge.hardware.sim import SimHardware
        from prc_control.edge.runtime.reference_buffer import SineSource

        cfg = copy.deepcopy(self.cfg)
        cfg["hardware"]["sim"]["faults"] = []
        cfg["loop"]["max_consecutive_overruns"] = 0
        hw = SimHardware(cfg["hardware"]["sim"], self.period_s, self.hw.safe_kpa)
        hw.set_output_stage(self.hw.stage.copy())  # the same PI paths as the device's
        try:
            hw.configure()
        except HardwareError:  # a rate multiple the built-in profile cannot split
            hw = SimHardware(cfg["hardware"]["sim"], self.period_s, self.hw.safe_kpa)
            hw.configure()
        hw.activate()
        shadow = ControlLoop(cfg, hw, lambda: Controller(self.ctrl_config),
                             Supervisor(cfg["supervisor"], self.period_s, 0),
                             ReferenceBuffer(cfg["reference"]["buffer_samples"]),
                             ring, 1.0)
        shadow.source = SineSource(0.1, 20.0, 30.0, self.period_s, -1)
        shadow.arm()
        shadow.start()
        return shadow

    def _install_watchdog(self) -> None:
        """Per-cycle services after the valve write: bridge, watchdog, status line."""
        interval = self.notifier.watchdog_interval_s
        status_every = max(1, int(round(1.0 / self.loop.wall_period_s)))
        watchdog_every = (max(1, int(interval / self.loop.wall_period_s))
                          if interval > 0 else 0)
        notifier, bridge = self.notifier, self.bridge
        if not notifier.enabled and bridge is None:
            return

        def tick(loop: ControlLoop) -> None:
            if bridge is not None:
                bridge.service(loop)
            if notifier.enabled:
                c = loop.cycles
                if watchdog_every and c % watchdog_every == 0:
                    notifier.watchdog()
                if c % status_every == 0:
                    notifier.status(self.status_text())

        self.loop.on_tick = tick

    def status_text(self) -> str:
        sup = self.loop.sup
        text = (f"{sup.state.name} cycles={self.loop.cycles} overruns={self.loop.overruns}"
                f" ref_index={self.loop.k_ref}")
        if sup.state == State.FAULT:
            text += f" fault={sup.fault.name}: {sup.fault_detail}"
        return text

    def _vent_all(self) -> None:
        """Deactivate (vent) and close every channel's hardware, each whatever another
        raised; the first error is raised after all were tried."""
        first: Exception | None = None
        for hw in self.hardware:
            try:
                if hw.state.name == "ACTIVE":
                    hw.deactivate()
            except Exception as exc:  # noqa: BLE001 - the other channels vent regardless
                first = first or exc
            finally:
                try:
                    hw.close()
                except Exception as exc:  # noqa: BLE001
                    first = first or exc
        if first is not None:
            raise first

    def shutdown(self) -> None:
        """Vent, deactivate, close, flush telemetry; safe to call more than once."""
        if self.commands is not None:
            # A controller that learned and did not diverge (a FAULT's state is not kept).
            for store, ch in zip(self.commands.channel_stores, self.loop.channels,
                                 strict=True):
                ran = (ch.ctrl.steps > ch.ctrl.config.lookahead
                       and ch.sup.state != State.FAULT)
                store.close(ch.ctrl if ran else None)
        try:
            self._vent_all()
        finally:
            if self.bridge is not None:
                self.bridge.close()  # answers what waits, ROS 2 calls too: then ROS 2 closes
                if self.bridge.ros is not None:
                    self.bridge.ros.close()
            self.notifier.stopping()
            if self.recorder is not None:
                self.recorder.close()
            if self.printer.is_alive():
                self.printer.close()
            else:
                self.printer.flush()
        why = f" on {self.stop_signal}" if self.stop_signal else ""
        self.log(f"stopped{why} after {self.loop.cycles} cycles: outputs vented, hardware "
                 f"closed; state {self.loop.sup.state.name}"
                 + (f" ({self.loop.sup.fault.name}: {self.loop.sup.fault_detail})"
                    if self.loop.sup.state == State.FAULT else ""))
        if self.recorder is not None:
            self.log(f"recorded {self.recorder.saved} telemetry records to "
                     f"{self.record_path} ({self.recorder.lost} lost)")
        self.notifier.close()
