"""The gains ``kp`` and ``kd`` as ROS 2 parameters (rcl_interfaces' parameter services).

Reads (get, types, list, describe) are answered at once on zenoh's thread from the
controller's configuration. A set becomes the protocol's own ``set_gains`` command in
the bridge's command queue (the same path as ``prc-host gains``), answered when the loop
has carried it out; a value that is not a number, out of range, or a parameter the edge
does not have is refused in its result by name, as rclcpp refuses it.

An edge of several joints has the gains of each as ``<joint>.kp`` and ``<joint>.kd``
(its channel's ``set_gains``, with ``channel``; a request naming several joints becomes
one command per joint, one after the other). ``set_parameters_atomically`` takes the
gains of one joint at a time: one command is all or nothing, several are not.
"""

from __future__ import annotations

import time

from prc_control.edge.control.controller import ControllerConfig
from prc_control.shared import protocol as P
from prc_control.shared.ros2 import params as R
from prc_control.shared.ros2 import wire as W
from prc_control.shared.ros2.messages import MessageError

GAINS = ("kp", "kd")
_DOC = {f.name: f.metadata["doc"] for f in ControllerConfig.__dataclass_fields__.values()
        if f.name in GAINS}


def gain_parameters(joints: tuple[str, ...]) -> dict[str, tuple[int | None, str]]:
    """Each gain parameter's channel index (None: the edge's one channel) and gain."""
    if len(joints) == 1:
        return {gain: (None, gain) for gain in GAINS}
    return {f"{joint}.{gain}": (i, gain) for i, joint in enumerate(joints) for gain in GAINS}


def _reply(query, key: str, seq: int, gid: bytes, payload: bytes) -> None:
    try:
        query.reply(key, payload, attachment=W.encode_attachment(seq, time.time_ns(), gid))
    finally:
        query.drop()


class _SetCall:
    """A ``set_parameters`` in the bridge's command queue: answers as its results once
    its commands (one per channel it sets, sent one after the other) are answered."""

    def __init__(self, query, key, seq, gid, service, results: list, bridge=None,
                 commands: tuple[bytes, ...] = ()) -> None:
        self.query, self.key, self.seq, self.gid = query, key, seq, gid
        # (ok, reason), or (None, i): the outcome of command i
        self.service, self.results = service, results
        self.bridge, self.commands = bridge, commands
        self.outcomes: list[tuple[bool, str]] = []

    def reply(self, _key: str, payload: bytes) -> None:
        msg = P.decode_reply(payload)
        self.outcomes.append((bool(msg["ok"]), "" if msg["ok"] else msg.get("error", "")))
        if len(self.outcomes) < len(self.commands):  # the next channel's command
            self.bridge.offer_query(self, self.commands[len(self.outcomes)])
            return
        results = [{"successful": self.outcomes[why][0], "reason": self.outcomes[why][1]}
                   if r is None else {"successful": r, "reason": why}
                   for r, why in self.results]
        body = {"result": results[0]} if self.service == "set_parameters_atomically" \
            else {"results": results}
        self.query.reply(self.key, R.encode_response(self.service, body),
                         attachment=W.encode_attachment(self.seq, time.time_ns(), self.gid))

    def drop(self) -> None:
        if len(self.outcomes) >= len(self.commands):  # the last command's answer is sent
            self.query.drop()


class ParameterServices:
    """Declare and serve the six parameter services of ``participant``'s node."""

    def __init__(self, participant) -> None:
        self.p = participant
        self.params = gain_parameters(participant.joints)

    def declare(self) -> None:
        p = self.p
        for service, type_name in R.SERVICES.items():
            fq = p.name(service)
            p._entity("SS", fq, type_name, p.QOS)
            key = p.key(fq, type_name)
            p._entities.append(p.session.declare_queryable(
                key, lambda q, k=key, s=service: self._on_call(q, k, s), complete=True))

    def _on_call(self, query, key: str, service: str) -> None:
        p = self.p
        att = p._attachment(service, query.attachment)
        try:
            if att is None:
                raise MessageError("missing_field", "")  # counted by _attachment already
            payload = b"" if query.payload is None else query.payload.to_bytes()
            req = R.decode_request(service, payload)
        except MessageError as exc:
            if att is not None:
                p._reject(service, exc.cause, str(exc))
            try:
                query.reply_err(f"{service}: refused (see the edge's /rosout)")
            finally:
                query.drop()
            return
        seq, gid = att[0], att[2]
        if service in ("set_parameters", "set_parameters_atomically"):
            self._set(query, key, seq, gid, service, req["parameters"])
            return
        _reply(query, key, seq, gid, R.encode_response(service, self._read(service, req)))

    def _value(self, name: str) -> float | None:
        if name not in self.params:
            return None
        index, gain = self.params[name]
        loop = self.p.loop
        ctrl = loop.ctrl if index is None else loop.channels[index].ctrl
        return getattr(ctrl.config, gain)

    def _read(self, service: str, req: dict) -> dict:
        if service == "get_parameters":
            return {"values": [R.double_value(self._value(n)) for n in req["names"]]}
        if service == "get_parameter_types":
            return {"types": [R.DOUBLE if n in self.params else R.NOT_SET
                              for n in req["names"]]}
        if service == "list_parameters":
            prefixes = req["prefixes"]  # a name under a prefix is "<prefix>.<rest>"
            names = [n for n in self.params if not prefixes
                     or any(n.startswith(f"{p}.") for p in prefixes)]
            found = sorted({p for p in prefixes for n in names if n.startswith(f"{p}.")})
            return {"result": {"names": names, "prefixes": found}}
        return {"descriptors": [self._describe(n) for n in req["names"]]}

    def _describe(self, name: str) -> dict:
        if name not in self.params:
            return {"name": name, "type": R.NOT_SET}
        index, gain = self.params[name]
        whose = "" if index is None else f" of joint {self.p.joints[index]}"
        return {"name": name, "type": R.DOUBLE, "description": f"{_DOC[gain]} (the PD "
                f"loop's gain{whose}; the edge's own units)", "floating_point_range": [
                    {"from_value": 0.0, "to_value": P.GAIN_MAX, "step": 0.0}]}

    def _set(self, query, key, seq, gid, service, params: list) -> None:
        results, gains = [], {}  # gains: channel index (or None) -> {gain: value}
        for name, kind, value in params:
            if name not in self.params:
                results.append((False, f"parameter {name!r} is not declared (the edge has "
                                       f"{', '.join(self.params)})"))
            elif kind not in (R.DOUBLE, R.INTEGER):
                results.append((False, f"{name}: a double, got parameter type {kind}"))
            elif not 0.0 <= float(value) <= P.GAIN_MAX:
                results.append((False, f"{name}: {value} outside [0, {P.GAIN_MAX:g}]"))
            else:
                index, gain = self.params[name]
                mine = gains.setdefault(index, {})
                mine[gain] = float(value)
                results.append((None, list(gains).index(index)))
        atomic = service == "set_parameters_atomically"
        if atomic:
            bad = [why for ok, why in results if ok is False]
            if len(gains) > 1:
                bad.append(f"the gains of {len(gains)} joints: set them one joint at a time "
                           f"(set_parameters sets several, not atomically)")
            results = [(False, "; ".join(bad)) if bad else (None, 0)]
        commands = tuple(P.encode_command("set_gains", **mine) if index is None else
                         P.encode_command("set_gains", channel=self.p.loop.channels[index].name,
                                          **mine) for index, mine in gains.items())
        call = _SetCall(query, key, seq, gid, service, results, self.p.bridge, commands)
        if commands and not (atomic and results[0][0] is False):
            self.p.bridge.offer_query(call, commands[0])
            return
        call.commands = ()
        call.reply("", P.encode_reply(False, error="nothing to set"))
        call.drop()
