"""The emulator's network side: RTDE (30004), dashboard (29999), script (30003) and the Robotiq URCap's
gripper socket (63352, ``robot.emulator.gripper``) on one loopback address, served by a single-threaded
selector loop that also steps the controller and the gripper once per control period (125 Hz CB3,
500 Hz e-Series) and streams each client's output recipe.

One thread and no locks: socket input is handled as it arrives (so the arrival time of every servo
command is stamped when it is read), and the controller step plus all output packages happen at the
period's deadline, after every package that arrived before it has been read (as a controller takes in
its inputs each cycle: the watchdog judges what the client sent, not when this loop got to it).  A side
channel (JSON lines on the process's stdin/stdout) takes fault injections and hands out the record;
``robot.emulator.testing.EmulatorProcess`` drives it from another process.  The side channel never
holds up a period: the record goes out in slices between ticks, and its pipe is written without
blocking.  (Encoding a cycle's record at once took this loop 30-40 ms at load 9 and more when busier; a
keep-alive kick sent meanwhile waited inside ur_rtde for the "ready" of a tick that did not come, and
the first tick afterwards found no input for over 100 ms and expired the watchdog.)
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import selectors
import socket
import struct
import sys
import time
import types
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field

from robot.emulator import rtde_wire as wire
from robot.emulator.controller import Controller, ControllerModel, Record
from robot.emulator.gripper import EmulatedRobotiq
from robot.robotiq import ROBOTIQ_PORT

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORT = 30003
PORTS = {RTDE_PORT: "rtde", DASHBOARD_PORT: "dashboard", SCRIPT_PORT: "script", ROBOTIQ_PORT: "gripper"}
GRIPPER_FAULT_KINDS = ("gripper_object", "gripper_fault", "drop_gripper")
EMULATOR_RT_PRIORITY = 10  # below the UR5 driver's (robot.ur5.RT_PRIORITY)
_MAX_PENDING_OUT = 4 * 1024 * 1024  # a client that stops reading this long is dropped
_REPLY_SLICE_S = 0.001  # the side channel's record is encoded at most this long at a time
_RECORD_CHUNK = 40  # record entries per encoded piece (a quarter of a millisecond at most, unloaded)


def ask_for_realtime() -> str:
    """SCHED_FIFO below the UR5 driver's, where the OS allows; says what it got.  A UR controller runs
    its control loop on a real-time CPU of its own, so it answers the driver within a period whatever
    else the machine does.  The emulator shares this machine's cores: at normal priority, a busy machine
    deschedules it for 100 ms and more, while ur_rtde's moveJ and kickWatchdog wait (sending nothing)
    for the control script's answer, and the emulator's own watchdog then expires on a driver that only
    waited for it."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(EMULATOR_RT_PRIORITY))
    except (OSError, AttributeError) as e:
        return f"normal scheduling (SCHED_FIFO refused: {e}; on a busy machine its answers may come late)"
    return f"SCHED_FIFO priority {EMULATOR_RT_PRIORITY}"


def check_loopback(host: str) -> str:
    """The address to bind, which must be an IPv4 address in 127.0.0.0/8 ("localhost" = 127.0.0.1)."""
    if host == "localhost":
        return "127.0.0.1"
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        raise ValueError(
            f"emulator host must be an IPv4 loopback address in 127.0.0.0/8, got {host!r}") from None
    if address.version != 4 or address not in ipaddress.ip_network("127.0.0.0/8"):
        raise ValueError(f"emulator host {host} is outside 127.0.0.0/8; the UR emulator binds loopback only")
    return host


@dataclass
class _Client:
    sock: socket.socket
    kind: str  # "rtde" | "dashboard" | "script" | "gripper"
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)


@dataclass
class _OutputRecipe:
    recipe_id: int
    names: list[str]
    types: list[str]
    layout: object
    every_n_ticks: int


@dataclass
class _RtdeSession:
    output: _OutputRecipe | None = None
    inputs: dict[int, tuple[list[str], list[str], object, list[int]]] = field(default_factory=dict)
    started: bool = False
    tick_count: int = 0


class EmulatorServer:
    """Binds the UR ports and the gripper's on ``host`` and runs until :meth:`stop` (or a ``stop``
    request).  ``gripper_object``: whether an object lies between the gripper's jaws at the start."""

    def __init__(self, host: str, controller: str = "cb3", *, unlock_delay_s: float = 5.0,
                 q0_rad: tuple[float, ...] | None = None, record_limit: int = 200_000, control=None,
                 gripper_object: bool = False) -> None:
        self.host = check_loopback(host)
        self.model = ControllerModel.named(controller)
        kwargs = {"unlock_delay_s": unlock_delay_s, "record_limit": record_limit}
        if q0_rad is not None:
            kwargs["q0_rad"] = q0_rad
        self.ctrl = Controller(self.model, **kwargs)
        self.gripper = EmulatedRobotiq(object_present=gripper_object)
        self.control = control  # JsonLineChannel of the side channel, or None
        # select(2), not epoll: epoll's timeout is whole milliseconds (CPython rounds it up), so each
        # tick came 0-1 ms late (median 0.5 ms, a quarter of an e-Series period) and the packages
        # that a controller sends every 2 ms came 1.1-2.9 ms apart; select's is microseconds.
        self.sel = selectors.SelectSelector()
        self.listeners: dict[int, socket.socket] = {}
        self.clients: dict[int, _Client] = {}
        self.rtde: dict[int, _RtdeSession] = {}
        self.refuse_until: dict[int, float] = {}  # port -> when it accepts connections again
        self.running = False
        self.overruns = 0
        self._requests: deque = deque()  # side-channel requests not yet answered, in order
        self._reply: Iterator[bytes] | None = None  # the record being written out in slices
        self._writing = False  # the side channel's output is registered for EVENT_WRITE
        self._open_listeners()
        if control is not None:
            self.sel.register(control, selectors.EVENT_READ, ("control", None))

    # ---- sockets -----------------------------------------------------------------------------------
    def _open_listeners(self, ports=tuple(PORTS)) -> None:
        for port in ports:
            kind = PORTS[port]
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((self.host, port))
            except OSError as e:
                s.close()
                self._close_listeners()
                raise OSError(f"cannot bind {self.host}:{port} ({kind}): {e.strerror}; "
                              "is another emulator using this address?") from e
            s.listen(8)
            s.setblocking(False)
            self.listeners[port] = s
            self.sel.register(s, selectors.EVENT_READ, ("listen", kind))

    def _close_listeners(self, ports=tuple(PORTS)) -> None:
        for port in ports:
            s = self.listeners.pop(port, None)
            if s is None:
                continue
            with contextlib.suppress(KeyError, ValueError):
                self.sel.unregister(s)
            s.close()

    def _accept(self, listener: socket.socket, kind: str) -> None:
        sock, _ = listener.accept()
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, kind)
        self.clients[sock.fileno()] = client
        self.sel.register(sock, selectors.EVENT_READ, ("client", client))
        if kind == "rtde":
            self.rtde[sock.fileno()] = _RtdeSession()
        elif kind == "dashboard":
            self._send(client, b"Connected: Universal Robots Dashboard Server\n")

    def _drop(self, client: _Client) -> None:
        fd = client.sock.fileno()
        self.clients.pop(fd, None)
        self.rtde.pop(fd, None)
        with contextlib.suppress(KeyError, ValueError):
            self.sel.unregister(client.sock)
        client.sock.close()

    def _send(self, client: _Client, data: bytes) -> None:
        if client.outbuf:
            client.outbuf += data
        else:
            try:
                n = client.sock.send(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self._drop(client)
                return
            if n < len(data):
                client.outbuf += data[n:]
        if len(client.outbuf) > _MAX_PENDING_OUT:
            self._drop(client)
        elif client.outbuf:
            self.sel.modify(client.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, ("client", client))

    def _flush(self, client: _Client) -> None:
        try:
            n = client.sock.send(client.outbuf)
        except BlockingIOError:
            return
        except OSError:
            self._drop(client)
            return
        del client.outbuf[:n]
        if not client.outbuf:
            self.sel.modify(client.sock, selectors.EVENT_READ, ("client", client))

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            if client.kind == "script" and client.inbuf:
                self.ctrl.load_program(client.inbuf.decode(errors="replace"))
            self._drop(client)
            return
        client.inbuf += data
        if client.kind == "rtde":
            self._on_rtde(client)
        elif client.kind == "dashboard":
            self._on_dashboard(client)
        elif client.kind == "gripper":
            self._on_gripper(client)
        else:
            self._on_script(client)

    # ---- the three protocols -----------------------------------------------------------------------
    def _on_dashboard(self, client: _Client) -> None:
        while b"\n" in client.inbuf:
            line, _, rest = bytes(client.inbuf).partition(b"\n")
            client.inbuf[:] = rest
            reply = self.ctrl.dashboard(line.decode(errors="replace"))
            self._send(client, reply.encode() + b"\n")
            if reply == "Disconnected":
                self._drop(client)
                return

    def _on_gripper(self, client: _Client) -> None:
        while b"\n" in client.inbuf:
            line, _, rest = bytes(client.inbuf).partition(b"\n")
            client.inbuf[:] = rest
            self._send(client, self.gripper.handle(line.decode(errors="replace").strip()).encode() + b"\n")

    def _on_script(self, client: _Client) -> None:
        """A ``def name():`` program is complete at its unindented ``end``; other lines run one by one."""
        text = client.inbuf.decode(errors="replace")
        lines = text.split("\n")
        if text.lstrip().startswith("def "):
            for i, line in enumerate(lines[1:], start=1):
                if line.rstrip() == "end":
                    self.ctrl.load_program("\n".join(lines[:i + 1]) + "\n")
                    client.inbuf[:] = "\n".join(lines[i + 1:]).encode()
                    return
            return
        *complete, partial = lines
        for line in complete:
            if line.strip():
                self.ctrl.load_program(line + "\n")
        client.inbuf[:] = partial.encode()

    def _on_rtde(self, client: _Client) -> None:
        try:
            messages = wire.split_messages(client.inbuf)
        except ValueError:
            self._drop(client)
            return
        session = self.rtde.get(client.sock.fileno())
        for msg_type, payload in messages:
            if session is None:
                return
            self._rtde_message(client, session, msg_type, payload)

    def _rtde_message(self, client: _Client, session: _RtdeSession, msg_type: int, payload: bytes) -> None:
        if msg_type == wire.DATA_PACKAGE:
            self._rtde_data(session, payload)
        elif msg_type == wire.REQUEST_PROTOCOL_VERSION:
            version = int.from_bytes(payload[:2], "big")
            self._send(client, wire.message(msg_type, bytes([1 if version in (1, 2) else 0])))
        elif msg_type == wire.GET_URCONTROL_VERSION:
            version = b"".join(v.to_bytes(4, "big") for v in self.model.version)
            self._send(client, wire.message(msg_type, version))
        elif msg_type == wire.SETUP_OUTPUTS:
            frequency = struct.unpack(">d", payload[:8])[0] if len(payload) >= 8 else 0.0
            names = [n for n in payload[8:].decode().split(",") if n]
            types = [wire.field_type(n) or "NOT_FOUND" for n in names]
            max_hz = 1.0 / self.model.period_s
            every = max(1, round(max_hz / frequency)) if frequency > 0 else 1
            ok = all(t != "NOT_FOUND" for t in types)
            recipe_id = 1 if ok else 0
            if ok:
                session.output = _OutputRecipe(recipe_id, names, types, wire.recipe_struct(types), every)
            self.ctrl.record.events.append({"t": time.monotonic(), "event": "rtde_outputs", "names": names,
                                            "frequency": frequency, "ok": ok})
            self._send(client, wire.message(msg_type, bytes([recipe_id]) + ",".join(types).encode()))
        elif msg_type == wire.SETUP_INPUTS:
            names = [n for n in payload.decode().split(",") if n]
            types = [wire.field_type(n) or "NOT_FOUND" for n in names]
            if all(t != "NOT_FOUND" for t in types):
                recipe_id = len(session.inputs) + 1
                layout = wire.recipe_struct(types)
                session.inputs[recipe_id] = (names, types, layout, wire.field_widths(types))
            else:
                recipe_id = 0
            self._send(client, wire.message(msg_type, bytes([recipe_id]) + ",".join(types).encode()))
        elif msg_type == wire.START:
            session.started = session.output is not None or bool(session.inputs)
            self._send(client, wire.message(msg_type, bytes([int(session.started)])))
        elif msg_type == wire.PAUSE:
            session.started = False
            self._send(client, wire.message(msg_type, b"\x01"))

    def _rtde_data(self, session: _RtdeSession, payload: bytes) -> None:
        if not payload or payload[0] not in session.inputs:
            return
        names, _types, layout, widths = session.inputs[payload[0]]
        try:
            flat = layout.unpack(payload)[1:]
        except Exception:
            return
        values, i = {}, 0
        for name, w in zip(names, widths, strict=True):
            values[name] = flat[i] if w == 1 else flat[i:i + w]
            i += w
        self.ctrl.apply_inputs(payload[0], values)

    def _stream_outputs(self) -> None:
        for fd, session in list(self.rtde.items()):
            out = session.output
            if not session.started or out is None:
                continue
            session.tick_count += 1
            if session.tick_count % out.every_n_ticks:
                continue
            flat: list = []
            for name, t in zip(out.names, out.types, strict=True):
                value = self.ctrl.output(name)
                if value is None:
                    value = _zero(t)
                if isinstance(value, (list, tuple)):
                    flat.extend(value)
                else:
                    flat.append(value)
            client = self.clients.get(fd)
            if client is not None:
                self._send(client, wire.message(wire.DATA_PACKAGE, out.layout.pack(out.recipe_id, *flat)))

    # ---- side channel ------------------------------------------------------------------------------
    def _on_control(self) -> None:
        requests = self.control.read_requests()
        if requests is None:
            self.running = False
            return
        self._requests.extend(requests)
        self._answer_requests()

    def _answer_requests(self) -> None:
        """Answer queued requests in order; a record reply is started here and written by
        :meth:`_pump_reply` between ticks (the requests behind it wait for it)."""
        while self._reply is None and self._requests:
            op, args, kwargs = self._requests.popleft()
            try:
                value = self._control_op(op, args, kwargs)
            except Exception as e:  # reported to the caller, never fatal to the emulator
                self.control.send(["error", f"{type(e).__name__}: {e}"])
                continue
            if isinstance(value, types.GeneratorType):
                self._reply = value
            else:
                self.control.send(["ok", value])
        self._flush_control()

    def _pump_reply(self, until_s: float) -> None:
        """Encode the record reply until ``until_s`` (or while the pipe's reader keeps up)."""
        while self._reply is not None and len(self.control.out) < _MAX_PENDING_OUT:
            try:
                self.control.out += next(self._reply)
            except StopIteration:
                self._reply = None
                self._answer_requests()
                break
            if time.monotonic() >= until_s:
                break
        self._flush_control()

    def _flush_control(self) -> None:
        done = self.control.flush()
        if done == self._writing:  # register for EVENT_WRITE while output waits, and only then
            self._writing = not done
            if self._writing:
                self.sel.register(self.control.wfd, selectors.EVENT_WRITE, ("control_out", None))
            else:
                self.sel.unregister(self.control.wfd)

    def _control_op(self, op: str, args: tuple, kwargs: dict):
        if op == "inject":
            (kind,) = args
            self.inject(kind, **kwargs)
            return None
        if op == "received":
            return _record_reply(self.ctrl.record)
        if op == "counts":
            return self.ctrl.record.counts()
        if op == "state":
            return {**self.ctrl.state(), "overruns": self.overruns, "gripper": self.gripper.snapshot(),
                    "clients": sorted(c.kind for c in self.clients.values()),
                    "listening": bool(self.listeners)}  # False while a drop_connection refuses
        if op == "clear":
            self.ctrl.record = Record(self.ctrl.record.limit)
            return None
        if op == "stop":
            self.running = False
            return None
        raise ValueError(f"unknown emulator request {op!r}")

    def inject(self, kind: str, **kw) -> None:
        if kind in GRIPPER_FAULT_KINDS:
            self._inject_gripper(kind, **kw)
            return
        if kind == "drop_connection":
            self.ctrl.inject(kind, **kw)  # validated and recorded
            self._drop_and_refuse(tuple(PORTS), float(kw.get("refuse_s", 0.0)))
            return
        self.ctrl.inject(kind, **kw)

    def _inject_gripper(self, kind: str, **kw) -> None:
        if kind == "gripper_object":
            self.gripper.set_object(bool(kw.get("present", True)), kw.get("contact_position"))
        elif kind == "gripper_fault":
            self.gripper.inject_fault(int(kw.get("code", 0x0E)))
        else:  # drop_gripper: only the URCap's socket, as when the URCap restarts
            self._drop_and_refuse((ROBOTIQ_PORT,), float(kw.get("refuse_s", 0.0)))
        self.ctrl.record.events.append({"t": time.monotonic(), "event": "fault", "kind": kind, **kw})

    def _drop_and_refuse(self, ports: tuple[int, ...], refuse_s: float) -> None:
        kinds = {PORTS[p] for p in ports}
        for client in list(self.clients.values()):
            if client.kind in kinds:
                self._drop(client)
        if refuse_s > 0:
            self._close_listeners(ports)
            self.refuse_until.update(dict.fromkeys(ports, time.monotonic() + refuse_s))

    # ---- the loop ----------------------------------------------------------------------------------
    def _handle(self, events) -> None:
        for key, mask in events:
            what, obj = key.data
            if what == "listen":
                self._accept(key.fileobj, obj)
            elif what == "control":
                self._on_control()
            elif what == "control_out":
                self._flush_control()
            elif obj.sock.fileno() in self.clients:
                if mask & selectors.EVENT_WRITE:
                    self._flush(obj)
                if mask & selectors.EVENT_READ and obj.sock.fileno() in self.clients:
                    self._read(obj)

    def serve(self) -> None:
        period = self.model.period_s
        self.running = True
        if self.control is not None:
            os.set_blocking(self.control.wfd, False)
        next_tick = time.monotonic()
        while self.running:
            replying = self._reply is not None and len(self.control.out) < _MAX_PENDING_OUT
            timeout = 0.0 if replying else max(0.0, next_tick - time.monotonic())
            self._handle(self.sel.select(timeout))
            if self._reply is not None:
                self._pump_reply(min(next_tick, time.monotonic() + _REPLY_SLICE_S))
            now = time.monotonic()
            if now < next_tick:
                continue
            self._handle(self.sel.select(0))  # every package that came before this tick, first
            late_s = time.monotonic() - next_tick
            if late_s > period:  # this loop did not run (its machine was busy; a controller's never is)
                self.ctrl.pardon(late_s)
            if self.ctrl.late_cycles > 0:
                self.ctrl.late_cycles -= 1
                time.sleep(self.ctrl.late_delay_s)  # an overrunning cycle: nothing is sent meanwhile
            self.ctrl.step(period)
            self.gripper.step(period)
            self._stream_outputs()
            next_tick += period
            if now - next_tick > 5 * period:
                self.overruns += 1
                next_tick = now + period
            reopen = tuple(p for p, until in self.refuse_until.items() if now >= until)
            if reopen:
                for p in reopen:
                    del self.refuse_until[p]
                self._open_listeners(reopen)
        self.close()

    def close(self) -> None:
        for client in list(self.clients.values()):
            self._drop(client)
        self._close_listeners()
        self.sel.close()
        if self.control is not None:  # the last replies (``stop``'s) still go out
            os.set_blocking(self.control.wfd, True)
            with contextlib.suppress(OSError):
                self.control.flush()


def _record_reply(record: Record) -> Iterator[bytes]:
    """The side channel's ``["ok", record]`` line in pieces, from a copy taken now (the record goes on
    growing while the pieces go out)."""
    parts = {name: list(getattr(record, name)) for name in Record.PARTS}
    yield b'["ok", {'
    for i, (name, items) in enumerate(parts.items()):
        yield f'{", " if i else ""}{json.dumps(name)}: ['.encode()
        for k in range(0, len(items), _RECORD_CHUNK):
            yield (", " if k else "").encode() + json.dumps(items[k:k + _RECORD_CHUNK])[1:-1].encode()
        yield b"]"
    yield b"}]\n"


def _zero(rtde_type: str):
    fmt = wire.TYPE_FORMATS[rtde_type]
    n = int(fmt[:-1] or 1)
    scalar = False if fmt[-1] == "?" else (0.0 if fmt[-1] == "d" else 0)
    return scalar if n == 1 else (scalar,) * n


class JsonLineChannel:
    """The side channel: one JSON array per line, requests on ``rfd``, replies on ``wfd`` (queued in
    ``out``, written as far as ``wfd`` takes them: all at once while it blocks, as before serving)."""

    def __init__(self, rfd: int, wfd: int) -> None:
        self.rfd, self.wfd = rfd, wfd
        self._buf = bytearray()
        self.out = bytearray()

    def fileno(self) -> int:
        return self.rfd

    def read_requests(self) -> list | None:
        """Complete requests now readable; None once the other side has closed the channel."""
        data = os.read(self.rfd, 65536)
        if not data:
            return None
        self._buf += data
        *lines, rest = self._buf.split(b"\n")
        self._buf = bytearray(rest)
        return [json.loads(line) for line in lines if line.strip()]

    def send(self, obj) -> None:
        self.out += json.dumps(obj).encode() + b"\n"
        self.flush()

    def flush(self) -> bool:
        """Write what ``wfd`` takes now; True once nothing is left."""
        while self.out:
            try:
                n = os.write(self.wfd, self.out)
            except BlockingIOError:
                return False
            del self.out[:n]
        return True


def main(argv: list[str] | None = None) -> int:
    """Entry point of the emulator process that ``EmulatorProcess`` starts (stdin/stdout: side channel)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m robot.emulator.server")
    parser.add_argument("--host", required=True)
    parser.add_argument("--controller", default="cb3")
    parser.add_argument("--options", default="{}", help="JSON keyword arguments of EmulatorServer")
    parser.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO (ignored where refused)")
    args = parser.parse_args(argv)
    if args.realtime:
        ask_for_realtime()
    channel = JsonLineChannel(sys.stdin.fileno(), sys.stdout.fileno())
    try:
        server = EmulatorServer(args.host, args.controller, control=channel, **json.loads(args.options))
    except (OSError, ValueError) as e:
        channel.send(["error", str(e)])
        return 2
    channel.send(["ready", {"period_s": server.model.period_s, "version": list(server.model.version)}])
    server.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
