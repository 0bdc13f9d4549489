"""The supervisor of a body of several channels: one state machine seen from outside.

Each channel keeps its own ``Supervisor`` (its limits, its checks' history, its latched
fault). ``Body`` is what the loop offers as ``loop.sup`` when there are several channels:
commands, the driver watch, the watchdog and the overrun check act on it, and so on every
channel at once. ``couple`` spreads a channel's new fault to the rest of its group in the
cycle it happened, before any output is written. A one-channel loop has no ``Body``: its
``loop.sup`` is the channel's own supervisor, as before.
"""

from __future__ import annotations

from prc_control.edge.runtime.supervisor import Fault, State

BODY = "*"  # the origin of a fault of the whole body (no one channel's check)


class Body:
    """The channels' supervisors as one.

    Parameters
    ----------
    channels : list
        The loop's channels (``edge/runtime/channel.py``), each with ``name``, ``group``
        and ``sup``.
    """

    def __init__(self, channels: list) -> None:
        self.channels = channels
        self._origin: dict[int, str] = {}  # channel index -> the channel its fault came from
        self._followed = 0  # faults latched by following another channel (counted once)

    # ---- what is reported ------------------------------------------------------------
    @property
    def state(self) -> State:
        """FAULT if any channel is; else RUNNING if any runs; else the lowest state."""
        states = [ch.sup.state for ch in self.channels]
        if State.FAULT in states:
            return State.FAULT
        if State.RUNNING in states:
            return State.RUNNING
        return min(states)

    def _first_fault(self):
        """The channel whose own check tripped first (its group mates followed it)."""
        faulted = [ch for ch in self.channels if ch.sup.state == State.FAULT]
        if not faulted:
            return None
        own = [ch for ch in faulted if self._origin.get(ch.index, ch.name) in (ch.name, BODY)]
        return min(own or faulted, key=lambda ch: ch.sup.fault_cycle)

    @property
    def fault(self) -> Fault:
        ch = self._first_fault()
        return Fault.NONE if ch is None else ch.sup.fault

    @property
    def fault_detail(self) -> str:
        ch = self._first_fault()
        if ch is None:
            return ""
        if self._origin.get(ch.index) == BODY:
            return ch.sup.fault_detail
        return f"channel {ch.name}: {ch.sup.fault_detail}"

    @property
    def fault_cycle(self) -> int:
        ch = self._first_fault()
        return -1 if ch is None else ch.sup.fault_cycle

    @property
    def fault_channel(self) -> str:
        """The name of the channel the latched fault came from ('' without one)."""
        ch = self._first_fault()
        return "" if ch is None or self._origin.get(ch.index) == BODY else ch.name

    @property
    def fault_group(self) -> str:
        ch = self._first_fault()
        return "" if ch is None or self._origin.get(ch.index) == BODY else ch.group

    @property
    def faults_total(self) -> int:
        """Faults latched by a channel's own check, not those its group took from it."""
        return sum(ch.sup.faults_total for ch in self.channels) - self._followed

    @property
    def checks(self):
        return self.channels[0].sup.checks

    @property
    def angle_min(self) -> float:
        return min(ch.sup.angle_min for ch in self.channels)

    @property
    def angle_max(self) -> float:
        return max(ch.sup.angle_max for ch in self.channels)

    @property
    def driving(self) -> bool:
        return self.state == State.RUNNING

    @property
    def cycle(self) -> int:
        return self.channels[0].sup.cycle

    @cycle.setter
    def cycle(self, n: int) -> None:
        for ch in self.channels:
            ch.sup.cycle = n

    # ---- transitions: every channel, or none -----------------------------------------
    def _all(self, name: str, needs: tuple[State, ...], change: str) -> str | None:
        bad = [ch for ch in self.channels if ch.sup.state not in needs]
        if bad:
            ch = bad[0]
            return (f"{name}: needs state {' or '.join(s.name for s in needs)}, channel "
                    f"{ch.name} is {ch.sup.state.name}")
        for ch in self.channels:
            getattr(ch.sup, change)()
        return None

    def arm(self) -> str | None:
        return self._all("arm", (State.VENTED,), "arm")

    def start(self) -> str | None:
        return self._all("start", (State.ARMED,), "start")

    def stop(self) -> str | None:
        """Every running channel to ARMED (a channel whose reference ended already is)."""
        if self.state != State.RUNNING:
            return f"stop: needs state RUNNING, state is {self.state.name}"
        for ch in self.channels:
            if ch.sup.state == State.RUNNING:
                ch.sup.stop()
        return None

    def disarm(self) -> str | None:
        return self._all("disarm", (State.ARMED, State.RUNNING), "disarm")

    def reset(self) -> str | None:
        """Every faulted channel to VENTED; the others must be VENTED already."""
        if self.state != State.FAULT:
            return f"reset: no fault latched (state {self.state.name})"
        busy = [ch for ch in self.channels if ch.sup.state in (State.ARMED, State.RUNNING)]
        for ch in busy:
            ch.sup.disarm()
        for ch in self.channels:
            if ch.sup.state == State.FAULT:
                ch.sup.reset()
        self._origin.clear()
        return None

    def trip(self, fault: Fault, detail: str) -> None:
        """A fault of the whole body (lost driver, overruns): every channel latches it,
        counted once."""
        tripped = 0
        for ch in self.channels:
            if ch.sup.state != State.FAULT:
                ch.sup.trip(fault, detail)
                self._origin[ch.index] = BODY
                tripped += 1
        self._followed += max(0, tripped - 1)

    def note_overruns(self, consecutive: int) -> None:
        for ch in self.channels:
            ch.sup.note_overruns(consecutive)

    # ---- the group rule, once per cycle ----------------------------------------------
    def couple(self, was_faulted: list[bool]) -> None:
        """A channel that faulted this cycle (``was_faulted[i]`` false before) faults the
        rest of its group, naming it, before the cycle writes any output."""
        for ch in self.channels:
            if was_faulted[ch.index] or ch.sup.state != State.FAULT:
                continue
            self._origin.setdefault(ch.index, ch.name)
            for mate in self.channels:
                if mate.group == ch.group and mate.sup.state != State.FAULT:
                    mate.sup.trip(ch.sup.fault, f"group {ch.group}: channel {ch.name} "
                                                f"faulted ({ch.sup.fault.name}: "
                                                f"{ch.sup.fault_detail})")
                    self._origin[mate.index] = ch.name
                    self._followed += 1
