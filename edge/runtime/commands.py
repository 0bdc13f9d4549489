"""The edge's commands: the one place that changes the loop's state, controller and settings.

The bridge decodes a command, calls ``Commands.run`` on the loop's thread between cycles and
encodes what comes back: a result map, a ``CommandError`` (valid but not allowed now), or a
``Pending`` whose reply comes later (a controller built off the loop's thread, a benchmark
in a child process); ``poll()``, once per cycle, finishes those.

Rules that keep an accepted change true to what the loop does:

* a new controller (``arm``, ``set_method``, ``set_config`` of the controller section) is
  built and timed by ``builder.Builder`` off the loop's thread and swapped in at a cycle
  boundary; one build at a time, and ``stop``, ``disarm``, ``reset``, ``status`` and
  ``get_config`` are never held behind one;
* the controller section changes only when not RUNNING, the supervisor section (the
  safety values: vent pressure, sensor limits, timeouts, divergence policy) only while
  VENTED; every key then takes effect in the loop, the supervisor and the hardware.
"""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
import tempfile
import time

from prc_control.edge.control.controller import Controller, ControllerConfig
from prc_control.edge.runtime.builder import Builder, BuildRefused, admit, check_footprint
from prc_control.edge.runtime.config import cross_checks, merge
from prc_control.edge.runtime.learned import LearnedStore
from prc_control.edge.runtime.running import RunningController
from prc_control.edge.runtime.supervisor import State
from prc_control.shared import commands as CT
from prc_control.shared.text import name_list

RUNTIME_SECTIONS = ("controller", "supervisor")


def controller_config(cfg: dict) -> ControllerConfig:
    """The controller of an edge configuration (its ``[controller]`` keys are
    ``ControllerConfig``'s fields; the period is the loop's)."""
    return ControllerConfig(period_s=1.0 / cfg["loop"]["rate_hz"], **cfg["controller"])


class CommandError(Exception):
    """A command that is valid but not allowed now; the message says why."""


class Pending:
    """A command answered later: ``result`` or ``error`` is set when ``done``."""

    def __init__(self, cmd: str) -> None:
        self.cmd = cmd
        self.done = False
        self.result: dict | None = None
        self.error = ""

    def finish(self, result: dict) -> None:
        self.done, self.result = True, result

    def fail(self, error: str) -> None:
        self.done, self.error = True, error


class Commands:
    """Every command of ``docs/protocol.md`` section 5 against one edge's loop.

    Parameters
    ----------
    cfg : dict
        The edge configuration; ``set_config`` and the gains update it in place.
    loop : ControlLoop
        The loop the commands act on (called only between its cycles).
    hardware : Hardware
        The outputs, whose vent value follows ``supervisor.safe_pressure_kpa``.
    status : callable
        ``status() -> dict``, the status map most commands return.
    """

    def __init__(self, cfg: dict, loop, hardware, status, log=None) -> None:
        self.cfg = cfg
        self.log = log or (lambda msg: None)
        self.learned = LearnedStore(cfg["learning"], cfg["device"]["name"], self.log)
        self.loop = loop
        # Several channels: each keeps its own learning, under <device>-<channel>.
        self.channel_stores = [self.learned] if loop.body is None else [
            LearnedStore(cfg["learning"], f"{cfg['device']['name']}-{ch.name}", self.log)
            for ch in loop.channels]
        self.hw = hardware
        self.status = status
        self.running = RunningController(cfg, loop, hardware)  # the one controller config
        self.builder = Builder(loop.wall_period_s)
        self._build: tuple | None = None  # (pending, apply(controller)) of the running build
        self._bench: tuple | None = None  # (pending, process, json path, t0)

    # ---- dispatch (from the command table, shared/commands.py) ------------------------
    def run(self, cmd: str, args: dict) -> dict | Pending:
        """One decoded command: its result, a ``Pending``, or ``CommandError``."""
        row = CT.BY_NAME.get(cmd)
        if row is None:
            raise CommandError(f"{cmd}: not handled")
        if not row.served_while_building:
            self._not_building(cmd)
        return getattr(self, row.handler)(args)

    def _status(self, args: dict) -> dict:
        return self.status()

    def _get_config(self, args: dict) -> dict:
        if args.get("channel") is None:
            return {"config": jsonable(self.cfg)}
        ch = self._targets("get_config", args)[0]
        return {"config": jsonable(self._channel_cfg(ch))}

    @staticmethod
    def _channel_cfg(ch) -> dict:
        """Channel ``ch``'s configuration as it runs: its controller section from its
        running controller (gains changed by ``set_gains`` included)."""
        return {**ch.cfg, "controller": ch.ctrl.section()}

    def _start(self, args: dict) -> dict:
        return self._transition("start", self.loop.start)

    def _stop(self, args: dict) -> dict:
        return self._transition("stop", self.loop.sup.stop)

    def _disarm(self, args: dict) -> dict:
        return self._transition("disarm", self.loop.sup.disarm)

    def _reset(self, args: dict) -> dict:
        return self._transition("reset", self.loop.sup.reset)

    def _transition(self, cmd: str, change) -> dict:
        """A state change (``change()`` returns an error text or None); a run ended by ``stop`` or
        ``disarm`` keeps what it learned."""
        loop, sup = self.loop, self.loop.sup
        was = sup.state
        err = change()
        if err:
            raise CommandError(err + _hint(sup))
        if cmd in ("stop", "disarm") and was == State.RUNNING:
            for store, ch in zip(self.channel_stores, loop.channels, strict=True):
                store.run_ended(ch.ctrl, ch.sup.state.name, ch.sup.fault.name, cmd)
        return self.status()

    def poll(self) -> list[Pending]:
        """Finish what completed since the last cycle (on the loop's thread)."""
        finished = []
        for store, ch in zip(self.channel_stores, self.loop.channels, strict=True):
            store.tick(ch.ctrl, ch.sup.state.name, ch.sup.fault.name)
            for pending, result, error in store.finished():
                if error:
                    pending.fail(error)
                else:
                    pending.finish(result)
                finished.append(pending)
        for _tag, ctrl, error in self.builder.done():
            pending, apply = self._build
            self._build = None
            try:
                if error:
                    raise CommandError(f"{pending.cmd}: {error}")
                pending.finish(apply(ctrl))
            except CommandError as exc:
                pending.fail(str(exc))
            finished.append(pending)
        if self._bench is not None:
            done = self._poll_bench()
            if done is not None:
                finished.append(done)
        return finished

    def close(self) -> list[Pending]:
        """Fail whatever is still pending (the edge is going away)."""
        out = []
        if self._build is not None:
            self._build[0].fail(f"{self._build[0].cmd}: edge shutting down")
            out.append(self._build[0])
            self._build = None
        if self._bench is not None:
            pending, proc, path, _ = self._bench
            proc.kill()
            proc.wait()
            os.unlink(path)
            pending.fail("bench: edge shutting down")
            out.append(pending)
            self._bench = None
        self.builder.close()
        return out

    def _not_building(self, cmd: str) -> None:
        if self._build is not None:
            raise CommandError(f"{cmd}: busy building a controller for "
                               f"{self._build[0].cmd}; retry when it has replied "
                               f"(stop, disarm and reset are always served)")

    def _later(self, cmd: str, config: ControllerConfig | list[ControllerConfig], apply,
               reuse=None) -> Pending:
        """Build ``config``'s controller (or each of a list's) off the loop's thread, then
        ``apply`` it (or the list)."""
        try:
            for one in config if isinstance(config, list) else [config]:
                check_footprint(one)
        except BuildRefused as exc:
            raise CommandError(f"{cmd}: {exc}") from None
        pending = Pending(cmd)
        self.builder.submit(cmd, config, self.loop.ctrl if reuse is None else reuse)
        self._build = (pending, apply)
        return pending

    # ---- run control -----------------------------------------------------------------
    def _arm(self, args: dict) -> Pending:
        fresh = args.get("fresh", False)
        sup = self.loop.sup
        if sup.state != State.VENTED:
            raise CommandError(f"arm: needs state VENTED, state is {sup.state.name}"
                               + _hint(sup))

        def apply(ctrls: list[Controller]) -> dict:
            said = [store.warm(ctrl, fresh)
                    for store, ctrl in zip(self.channel_stores, ctrls, strict=True)]
            err = self.loop.arm_with(ctrls)
            if err:
                raise CommandError(err + _hint(self.loop.sup))
            for line in said:
                self.log(line)
            return {**self.status(), "learned": said[0] if len(said) == 1 else said}
        chans = self.loop.channels
        return self._later("arm", [ch.ctrl.config for ch in chans], apply,
                           [ch.ctrl for ch in chans])

    # ---- learned state ---------------------------------------------------------------
    def _learned(self, args: dict) -> dict | Pending:
        """save (now), load (into the armed controller), list, clear the learned states;
        on an edge of several channels, of the ``channel`` named (``list`` and ``clear``:
        of every channel without one)."""
        action = args["action"]
        if self.loop.body is None:
            self._targets("learned", args)  # a name the edge lacks is refused
            return self._learned_one(action, self.learned, self.loop.ctrl, self.loop.sup)
        named = args.get("channel") is not None
        if not named and action in ("save", "load"):
            raise CommandError(f"learned {action}: this edge has {len(self.loop.channels)} "
                               f"channels, each with its own learned state: name one "
                               f"(channel = one of {', '.join(self.names())})")
        chans = self._targets("learned", args)
        said = {ch.name: self._learned_one(action, self.channel_stores[ch.index], ch.ctrl,
                                           ch.sup if action == "load" else self.loop.sup)
                for ch in chans}
        if named:
            return said[chans[0].name]
        if action == "clear":
            return {"removed": [f for one in said.values() for f in one["removed"]]}
        return {"directory": str(self.learned.directory), "channels": said}

    def names(self) -> list[str]:
        return [ch.name for ch in self.loop.channels]

    def _learned_one(self, action: str, store: LearnedStore, ctrl: Controller,
                     sup) -> dict | Pending:
        from prc_control.edge.control import learned_state as LS

        if not store.enabled and action != "clear":
            raise CommandError(f"learned {action}: no state directory: set "
                               f"learning.state_dir in the edge's configuration file (or "
                               f"run it with $STATE_DIRECTORY, as systemd's StateDirectory= "
                               f"does) and restart it; without one, the last run's learning "
                               f"is kept in memory only, until the edge stops")
        if action == "list":
            return {"directory": str(store.directory),
                    "states": LS.listing(store.directory, store.device),
                    "current": LS.file_name(store.device, ctrl.config)}
        if action == "save":
            pending = Pending("learned")
            store.snapshot(ctrl, "request", pending)
            return pending
        if sup.state == State.RUNNING:
            raise CommandError(f"learned {action}: not while RUNNING; stop it first")
        if action == "clear":
            store.forget()
            return {"removed": LS.clear(store.directory, store.device) if store.enabled
                    else []}
        if sup.state != State.ARMED:
            raise CommandError(f"learned load: needs state ARMED (it loads into the armed "
                               f"controller), state is {sup.state.name}")
        said = store.load_file(ctrl)
        if "refused" in said or said.startswith("no learned"):
            raise CommandError(f"learned load: {said}")
        return {**self.status(), "learned": said}

    # ---- controller ------------------------------------------------------------------
    def _targets(self, cmd: str, args: dict) -> list:
        """The channels ``args["channel"]`` names (every one without it), removed from
        ``args``; a name the edge does not have is a ``CommandError``."""
        name = args.pop("channel", None)
        if name is None:
            return list(self.loop.channels)
        try:
            return [self.loop.channel(name)]
        except KeyError as exc:
            raise CommandError(f"{cmd}: {exc.args[0]}") from None

    def _set_gains(self, args: dict) -> dict:
        """Gains change in place: the incremental law makes it bumpless."""
        chans = self._targets("set_gains", args)
        try:
            for ch in chans:
                ch.ctrl.config.replace(**args)  # every channel accepts them, or none changes
            for ch in chans:
                if ch is self.loop.channels[0]:
                    self.running.set_gains(**args)
                else:
                    ch.ctrl.set_gains(**args)
        except ValueError as exc:
            raise CommandError(f"set_gains: {exc}") from None
        return self.status()

    def _set_method(self, args: dict) -> Pending:
        """A new controller; while running, it starts from the command being applied."""
        chans = self._targets("set_method", args)
        try:
            configs = [ch.ctrl.config.replace(**args) for ch in chans]
        except ValueError as exc:
            raise CommandError(f"set_method: {exc}") from None

        def apply(new: list[Controller]) -> dict:
            first = self.loop.channels[0]
            for ch, ctrl in zip(chans, new, strict=True):
                if ch is first:
                    self.running.take_over(ctrl)
                else:
                    if ch.sup.state == State.RUNNING:
                        ctrl.take_over(ch.ctrl)
                    ch.ctrl = ctrl
                self.channel_stores[ch.index].forget()  # a new method learns from zero
            return self.status()
        return self._later("set_method", configs, apply, [ch.ctrl for ch in chans])

    # ---- configuration ---------------------------------------------------------------
    def _set_config(self, args: dict) -> dict | Pending:
        changes = args["changes"]
        sup = self.loop.sup
        chans = self._targets("set_config", args)  # a name the edge lacks is refused
        bad = [k for k in changes if k not in RUNTIME_SECTIONS]
        if bad:
            raise CommandError(f"set_config: section(s) {name_list(bad)} cannot change at "
                               f"run time (only {', '.join(RUNTIME_SECTIONS)}); edit the "
                               f"file and restart")
        if sup.state == State.RUNNING:
            raise CommandError("set_config: not while RUNNING (stop first)")
        if changes.get("supervisor") and sup.state != State.VENTED:
            raise CommandError(f"set_config: the supervisor's safety values change only "
                               f"while VENTED, state is {sup.state.name}"
                               + (" (disarm first)" if sup.state == State.ARMED
                                  else _hint(sup)))
        if self.loop.body is not None:
            return self._set_channels_config(changes, chans)
        trial = copy.deepcopy(self.cfg)
        problems = merge(trial, changes) or cross_checks(trial)
        if problems:
            raise CommandError("set_config: " + "; ".join(problems))
        if trial["controller"]["lookahead"] != self.cfg["controller"]["lookahead"]:
            raise CommandError("set_config: controller.lookahead sizes the loop's buffers; "
                               "change it in the file and restart")
        try:
            config = controller_config(trial)
        except ValueError as exc:
            raise CommandError(f"set_config: {exc}") from None

        def apply(ctrl: Controller | None) -> dict:
            state = self.loop.sup.state
            if state == State.RUNNING or (changes.get("supervisor")
                                          and state != State.VENTED):
                raise CommandError(f"set_config: state changed to {state.name} while the "
                                   f"controller was built; nothing changed")
            self._apply_config(trial, ctrl)
            return {"config": jsonable(self.cfg)}
        if trial["controller"] == self.cfg["controller"]:
            return apply(None)  # the controller and its learning stay as they are
        return self._later("set_config", config, apply)

    def _set_channels_config(self, changes: dict, chans: list) -> dict | Pending:
        """``set_config`` on an edge of several channels: each channel named (every one
        without ``channel``) takes the changes on its own configuration; all or none."""
        trials = []
        for ch in chans:
            trial = copy.deepcopy(self._channel_cfg(ch))
            problems = merge(trial, changes) or cross_checks(trial)
            if not problems and trial["controller"]["lookahead"] != ch.cfg["controller"][
                    "lookahead"]:
                problems = ["controller.lookahead sizes the loop's buffers; change it in "
                            "the file and restart"]
            if problems:
                raise CommandError(f"set_config: channel {ch.name}: " + "; ".join(problems))
            trials.append(trial)
        rebuild = [(ch, t) for ch, t in zip(chans, trials, strict=True)
                   if t["controller"] != ch.ctrl.section()]
        try:
            configs = [controller_config(t) for _, t in rebuild]
        except ValueError as exc:
            raise CommandError(f"set_config: {exc}") from None

        def apply(ctrls: list[Controller]) -> dict:
            state = self.loop.sup.state
            if state == State.RUNNING or (changes.get("supervisor")
                                          and state != State.VENTED):
                raise CommandError(f"set_config: state changed to {state.name} while the "
                                   f"controllers were built; nothing changed")
            for ch, trial in zip(chans, trials, strict=True):
                if trial["supervisor"] != ch.cfg["supervisor"]:
                    self.running.reconfigure_channel(ch, trial["supervisor"])
            for (ch, _), ctrl in zip(rebuild, ctrls, strict=True):
                if ch.index == 0:
                    self.running.replace(ctrl)
                else:
                    ch.ctrl = ctrl
                self.channel_stores[ch.index].forget()  # another configuration: from zero
            for ch, trial in zip(chans, trials, strict=True):
                ch.cfg["controller"] = trial["controller"]
            return {"channels": {ch.name: jsonable(self._channel_cfg(ch)) for ch in chans}}
        if not rebuild:
            return apply([])
        return self._later("set_config", configs, apply, [ch.ctrl for ch, _ in rebuild])

    def _apply_config(self, trial: dict, ctrl: Controller | None) -> None:
        if trial["supervisor"] != self.cfg["supervisor"]:
            self.running.reconfigure_supervisor(trial["supervisor"])
        if ctrl is not None:
            self.running.replace(ctrl)  # built from ``config``: the section follows
            self.learned.forget()  # another controller configuration learns from zero

    # ---- benchmark in a child process (the loop keeps running) -------------------------
    def _start_bench(self, args: dict) -> Pending:
        if self._bench is not None:
            raise CommandError("bench: already running")
        out = tempfile.NamedTemporaryFile(suffix=".json", delete=False)
        out.close()
        cmd = [sys.executable, "-m", "prc_control.edge.cli", "bench", "cost", "--json", out.name]
        if args.get("quick", True):
            cmd.append("--quick")
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                env={**os.environ, "PRC_BENCH_CHILD": "1"})
        pending = Pending("bench")
        self._bench = (pending, proc, out.name, time.monotonic())
        return pending

    def _poll_bench(self) -> Pending | None:
        pending, proc, path, t0 = self._bench
        if proc.poll() is None:
            return None
        self._bench = None
        try:
            if proc.returncode == 0:
                with open(path) as fh:
                    result = json.load(fh)
                result["wall_s"] = time.monotonic() - t0
                pending.finish(result)
            else:
                err = proc.stderr.read().decode(errors="replace")[-500:] if proc.stderr else ""
                pending.fail(f"bench failed ({proc.returncode}): {err}")
        finally:
            os.unlink(path)
        return pending


def admit_at_start(ctrl: Controller, wall_period_s: float) -> str | None:
    """A warning when the configured controller cannot keep the loop's rate."""
    try:
        admit(ctrl, wall_period_s)
    except BuildRefused as exc:
        return f"controller: {exc}: expect overruns"
    return None


def _hint(sup) -> str:
    if sup.state == State.FAULT:
        return (f" ({sup.fault.name} at cycle {sup.fault_cycle}: clear it with the "
                f"command reset)")
    return ""


def jsonable(cfg: dict) -> dict:
    """The configuration as msgpack/JSON can carry it (non-finite floats as strings)."""
    out = {}
    for k, v in cfg.items():
        if isinstance(v, dict):
            out[k] = jsonable(v)
        elif isinstance(v, float) and not math.isfinite(v):
            out[k] = str(v)
        else:
            out[k] = v
    return out
