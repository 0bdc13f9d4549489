"""``prc-host foxglove``: every device live in Foxglove (or Lichtblick), with controls.

A host process that subscribes like the recorder (``DeviceRelay``: nothing on the edge
changes, its loop is not slowed) and serves the Foxglove SDK's WebSocket server
(``foxglove.websocket.v1``). Each device gets the channels of ``host/tools/channels.py``,
the services ``/<device>/arm|start|stop|disarm|reset|vent`` (request: an empty JSON
object; response: ``{"ok", "device", "state", "error"}``) and the parameters
``/<device>/kp`` (kPa/deg) and ``/<device>/kd`` (kPa s/deg), set with ``set_gains`` (and,
on a device of several channels, ``/<device>/<channel>/kp|kd`` for one channel).

A device started from here is driven by this process: it holds the device's driver token
from the ``start`` on (its edge latches DRIVER_LOST if this process dies or loses its
network), and on Ctrl-C or SIGTERM it stops every device it started that still runs.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

from prc_control.host.net import common as C
from prc_control.host.net.client import CommandFailed, EdgeClient
from prc_control.host.tools import channels as CH
from prc_control.host.tools.relay import DeviceRelay
from prc_control.shared import protocol as P

DESCRIPTION = """\
Serve every device (or one) live to Foxglove or Lichtblick: open the app, "Open
connection" -> "Foxglove WebSocket" -> ws://HOST:PORT, and import the layout
deploy/foxglove/prc-layout.json (made for the device edge-1: rename the topics for
another, or write one with --write-layout). Channels per device: /<device>/telemetry
(one message per control cycle; /<device>/<channel>/telemetry per channel of a device
of several), /status, /events, /config, /annotation. Services per device: arm, start,
stop, disarm, reset, vent (disarm whatever runs). Parameters per device: kp and kd (the
PD gains, set in place; /<device>/<channel>/kp and kd per channel of a device of
several). A device started from here stops when this command stops (Ctrl-C, SIGTERM),
and its edge stops it (DRIVER_LOST) if this process dies or loses its network."""

EXAMPLES = """\
  prc-host foxglove                                  # every device, ws://127.0.0.1:8765
  prc-host foxglove --device edge-1 --port 8766
  prc-host foxglove --device gripper --write-layout gripper-layout.json  # a panel per channel
  prc-host foxglove --host 0.0.0.0 --connect tcp/192.168.1.20:7447   # reachable on the LAN
"""

SERVICES = ("arm", "start", "stop", "disarm", "reset", "vent")
GAINS = ("kp", "kd")
EMPTY_SCHEMA = b'{"type":"object","properties":{},"additionalProperties":false}'
RESPONSE_SCHEMA = (b'{"type":"object","properties":{"ok":{"type":"boolean"},'
                   b'"device":{"type":"string"},"state":{"type":"string"},'
                   b'"error":{"type":"string"}},"required":["ok","device"]}')


class FoxgloveView(DeviceRelay):
    """The relay with a WebSocket server as its sink, services and parameters.

    Parameters
    ----------
    session : zenoh.Session
        An open session.
    prefix : str
        Key prefix.
    device : str or None
        One device, or None / ``"all"``.
    host, port : str, int
        Where the WebSocket server listens (port 0: any free port, see ``self.port``).
    command_timeout_s : float
        Timeout of the commands the services send.
    """

    def __init__(self, session, prefix: str = P.DEFAULT_PREFIX, device: str | None = None,
                 host: str = "127.0.0.1", port: int = 8765,
                 command_timeout_s: float = 5.0) -> None:
        import foxglove
        from foxglove.websocket import Capability

        self.command_timeout_s = command_timeout_s
        self.clients: dict[str, EdgeClient] = {}
        self.tokens: dict[str, object] = {}  # devices this view started: their driver token
        self._lock = threading.Lock()  # the SDK calls services and parameters on its threads
        ctx = foxglove.Context()
        self.server = foxglove.start_server(
            name="prc-control", host=host, port=port, context=ctx,
            capabilities=[Capability.Services, Capability.Parameters],
            supported_encodings=["json"], server_listener=_listener(self))
        self.port = self.server.port
        super().__init__(session, ctx, prefix, device, queue=65536)

    def _new_device(self, device: str) -> None:
        import foxglove

        self.clients[device] = EdgeClient(self.session, device, self.prefix)
        json_schema = foxglove.Schema(name="prc.Empty", encoding="jsonschema",
                                      data=EMPTY_SCHEMA)
        reply_schema = foxglove.Schema(name="prc.CommandResult", encoding="jsonschema",
                                       data=RESPONSE_SCHEMA)
        services = [foxglove.Service(
            f"/{device}/{op}", handler=lambda req, d=device, op=op: self.call(d, op),
            schema=foxglove.ServiceSchema(
                f"prc.{op}", request=foxglove.MessageSchema(encoding="json", schema=json_schema),
                response=foxglove.MessageSchema(encoding="json", schema=reply_schema)))
            for op in SERVICES]
        self.server.add_services(services)

    # ---- services (the SDK's threads) ------------------------------------------------
    def call(self, device: str, op: str) -> bytes:
        """Carry out one service call; the JSON response says what happened."""
        with self._lock:
            client = self.clients[device]
            try:
                state = self._command(client, op)
            except CommandFailed as exc:
                return CH.json_bytes({"ok": False, "device": device, "error": str(exc)})
            return CH.json_bytes({"ok": True, "device": device, "state": state, "error": ""})

    def _command(self, client: EdgeClient, op: str) -> str:
        timeout = self.command_timeout_s
        if op == "vent":  # outputs vented whatever the state: disarm what is armed or runs
            st = client.command("status", timeout_s=timeout)
            if st["state"] not in ("ARMED", "RUNNING"):
                return st["state"]
            op = "disarm"
        if op == "start" and client.keys.device not in self.tokens:
            from prc_control.host.net.motion import driver_token

            self.tokens[client.keys.device] = driver_token(client)
        return client.command(op, timeout_s=timeout)["state"]

    # ---- parameters (the SDK's threads) ----------------------------------------------
    def parameters(self, names: list[str]) -> list:
        """The gains of every device (or those named) from their last status; of each
        channel too on a device of several (``/<device>/<channel>/kp``)."""
        import foxglove

        out = []
        for device, track in list(self.tracks.items()):
            channels = track.last_status.get("channels") or []
            owners = [(f"/{device}", track.last_status)] + (
                [(f"/{device}/{c.get('name')}", c) for c in channels if isinstance(c, dict)]
                if len(channels) > 1 else [])
            for head, st in owners:
                for gain in GAINS:
                    name = f"{head}/{gain}"
                    value = st.get(gain)
                    if (not names or name in names) and isinstance(value, (int, float)):
                        out.append(foxglove.Parameter(name, value=float(value)))
        return out

    def set_parameters(self, params: list) -> list:
        """``set_gains`` for each ``/<device>/kp|kd`` (every channel) or
        ``/<device>/<channel>/kp|kd``; the values the edges now have."""
        from foxglove import StatusLevel

        changes: dict[tuple[str, str | None], dict] = {}
        for p in params:
            parts = p.name.strip("/").split("/")
            device, channel, gain = (parts[0], None if len(parts) == 2 else parts[1],
                                     parts[-1]) if len(parts) in (2, 3) else ("", None, "")
            value = p.get_value()
            if device not in self.clients or gain not in GAINS or isinstance(value, bool) \
                    or not isinstance(value, (int, float)):
                self.server.publish_status(f"parameter {p.name}={value!r}: not a gain of a "
                                           f"known device (/<device>/kp or kd, or "
                                           f"/<device>/<channel>/kp or kd, a number)",
                                           StatusLevel.Error)
                continue
            changes.setdefault((device, channel), {})[gain] = float(value)
        with self._lock:
            for (device, channel), gains in changes.items():
                extra = {"channel": channel} if channel is not None else {}
                try:
                    st = self.clients[device].command("set_gains", timeout_s=5.0, **gains,
                                                      **extra)
                except CommandFailed as exc:
                    self.server.publish_status(str(exc), StatusLevel.Error)
                    continue
                self.tracks[device].last_status.update(
                    {k: st[k] for k in ("kp", "kd", "channels") if k in st})
        return self.parameters([p.name for p in params])

    # ---- lifecycle -------------------------------------------------------------------
    def close(self, out=sys.stderr) -> None:
        """Stop every device this view started that still runs, then the server."""
        from prc_control.host.net.motion import stop_text

        with self._lock:
            for device, token in self.tokens.items():
                print(f"foxglove: {stop_text(self.clients[device])}", file=out, flush=True)
                token.undeclare()
            self.tokens.clear()
        self.undeclare()
        self.server.stop()

    def run(self, seconds: float | None, stop: C.StopFlag, idle_s: float = 0.002) -> None:
        t0 = time.monotonic()
        while not stop and (seconds is None or time.monotonic() - t0 < seconds):
            if self.poll() == 0:
                stop.wait(idle_s)


def _listener(view: FoxgloveView):
    """The SDK's ``ServerListener``: parameters go to the view (the rest: its defaults)."""
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_get_parameters(self, client, param_names, request_id=None):
            return view.parameters(list(param_names))

        def on_set_parameters(self, client, parameters, request_id=None):
            return view.set_parameters(list(parameters))

    return Listener()


def write_layout(args: argparse.Namespace, prefix: str) -> int:
    """``--write-layout FILE``: the layout of ``--device`` (a panel per channel of a
    device of several), from its status; then exit."""
    from prc_control.host.net.references import channel_names
    from prc_control.host.tools.foxglove_layout import layout_text

    if args.device in (None, "all"):
        raise SystemExit("prc-host foxglove: --write-layout needs --device NAME (a layout "
                         "is made for one device)")
    session = C.open_from_args(args)
    try:
        st = EdgeClient(session, args.device, prefix).command("status")
    except CommandFailed as exc:
        raise SystemExit(f"prc-host foxglove: --write-layout: {exc}") from None
    finally:
        session.close()
    names = channel_names(st)
    try:
        with open(args.write_layout, "w") as fh:
            fh.write(layout_text(args.device, names))
    except OSError as exc:
        raise SystemExit(f"prc-host foxglove: --write-layout {args.write_layout}: "
                         f"{exc.strerror}") from None
    what = f"channels {', '.join(names)}" if names and len(names) > 1 else "one channel"
    print(f"foxglove: wrote the layout of {args.device} ({what}) to {args.write_layout}")
    return 0


def run(args: argparse.Namespace) -> int:
    prefix = C.check_prefix(args.prefix)
    if args.write_layout:
        return write_layout(args, prefix)
    if not 0 <= args.port <= 65535:
        raise SystemExit(f"prc-host foxglove: --port {args.port}: must be 0 .. 65535")
    if args.seconds is not None and not args.seconds > 0:
        raise SystemExit("prc-host foxglove: --seconds must be > 0")
    session = C.open_from_args(args)
    stop = C.StopFlag()
    try:
        try:
            view = FoxgloveView(session, prefix, args.device, args.host, args.port)
        except Exception as exc:  # noqa: BLE001 - the SDK's error when it cannot listen
            raise SystemExit(f"prc-host foxglove: cannot serve on {args.host}:{args.port}: "
                             f"{exc}") from None
        print(f"foxglove: ws://{args.host}:{view.port} serving {view.key.rsplit('/', 1)[0]}/*"
              f" (open it in Foxglove: Open connection -> Foxglove WebSocket)",
              file=sys.stderr, flush=True)
        try:
            view.run(args.seconds, stop)
        finally:
            view.close()
        print("foxglove: stopped" + (f" on {stop.signal}" if stop.signal else ""),
              file=sys.stderr, flush=True)
    finally:
        session.close()
        stop.restore()
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("foxglove", help="every device live in Foxglove, with controls",
                       **C.parser_kwargs(DESCRIPTION, EXAMPLES))
    p.add_argument("--device", metavar="D", default="all",
                   help="one device, or 'all' (default)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address the WebSocket server listens on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="its port (default 8765; 0: any)")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--write-layout", metavar="FILE.json",
                   help="write a layout for --device (a panel per channel of a device of "
                        "several) from its status, and exit")
    C.add_zenoh_args(p)
    p.set_defaults(func=run, needs=("foxglove",))
