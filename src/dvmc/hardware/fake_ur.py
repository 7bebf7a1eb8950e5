"""A fake UR controller on one loopback address, speaking the real protocols, for tests and for
trying the hardware set-up without a robot (``dvmc fake-ur --host 127.0.0.2``).

The unmodified ``ur_rtde`` connects to it. What it serves (all ports are UR's fixed ones, so
each fake needs its own address: 127.0.0.2, 127.0.0.3, ...):

* **RTDE (30004)**, protocol version 2 as UR's RTDE guide defines it
  (:mod:`dvmc.hardware.rtde_protocol`): protocol version, controller version (5.11.1),
  output recipes at the requested frequency (up to 500 Hz), input recipes (``IN_USE`` when a
  register belongs to another live client), data packages both ways, start and pause.
* **Dashboard server (29999)**: greeting, ``PolyscopeVersion``, ``get serial number``,
  ``is in remote control``, ``robotmode``, ``safetystatus``, ``programState``, ``running``,
  ``stop``, ``play``, ``pause``, ``unlock protective stop``, ``close safety popup``, ``quit``...
* **Script ports (30001-30003)**: takes the program ``ur_rtde`` uploads (its control script
  ``def rtde_control(): ... end``) and runs it, emulated: what that script does is
  reproduced here, command by command, from ``ur_rtde``'s ``rtde_control.script``. Every
  2 ms (the script's ``sync()``) it reads the command in ``input_int_register_0``: real-time
  commands (servoJ 11 and the others listed in the uploaded script's main loop) are processed
  and answered "ready" (``output_int_register_0 = 1``) at once; any other command is
  processed once and answered "done" (2) until the command register returns to 0; 255 ends
  the script. Emulated: servoJ (11; target in ``input_double_register_0..5``, time, lookahead,
  gain in 8, 9, 10), servoStop (16), stopJ/stopL (34/33), set_watchdog (35: the RTDE watchdog
  on ``input_int_register_0``, action "stop"), triggerProtectiveStop (31); other commands are
  answered "done" and counted in :attr:`unsupported`.

The plant: six joints following the servo target with a first-order lag of time constant
``lookahead_time / 4`` (25 ms at the default 0.1 s), speed limited to 3.14 rad/s and
acceleration to 40 rad/s² (UR's joint maxima); without servoing the joints decelerate to rest.
This is a simplification (the real servo law is UR's own), enough to close a loop.

Digital I/O: the ``standard``/``configurable``/``tool_digital_output(_mask)`` input fields
(``ur_rtde``'s I/O interface) set ``actual_digital_output_bits`` (standard bits 0-7,
configurable 8-15, tool 16-17, as UR numbers them); each change is an event in the log
("digital out tool 0 = 1"). An emulated gripper (``gripper=("tool", 0, 2)``, the command's
``--gripper tool:0:2``) raises standard digital input 2 (object detected) ``GRIP_CLOSE_S``
after that output closes and lowers it when it opens; :meth:`slip` (SIGHUP) makes the held
object fall (the input drops while the jaws stay closed).

Faults, for tests (methods) and for the command (signals): :meth:`protective_stop` (SIGUSR1):
the arm stops, ``safety_status_bits`` bit 2 and ``safety_mode`` 3 are set and the program is
paused, latched until ``unlock protective stop`` on the dashboard; the watchdog: no input
package for longer than ``1 / min_frequency`` stops the program; :meth:`go_silent` (SIGUSR2):
every connection stays open but nothing is answered or sent any more (a hung controller);
:meth:`drop_links` (or ending the process): every connection is closed and new ones refused
(a lost link).
"""

from __future__ import annotations

import logging
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dvmc.hardware import rtde_protocol as rp

log = logging.getLogger(__name__)

CONTROLLER_VERSION = (5, 11, 1, 108318)
POLYSCOPE = "URSoftware 5.11.1.108318 (Jul 07 2021)"
SERIAL = "20205500000"

# runtime_state (RTDE guide)
STOPPING, STOPPED, PLAYING, PAUSING, PAUSED, RESUMING = range(6)
# safety_status_bits
NORMAL_MODE_BIT, PROTECTIVE_STOP_BIT = 0, 2
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP = 1, 3
ROBOT_MODE_RUNNING = 7
JOINT_RUNNING_MODE = 253

CMD_NONE, CMD_SERVOJ, CMD_SERVO_STOP = 0, 11, 16
CMD_PROTECTIVE_STOP, CMD_STOPL, CMD_STOPJ, CMD_SET_WATCHDOG, CMD_STOP_SCRIPT = 31, 33, 34, 35, 255
#: the script's real-time commands when the uploaded script does not list them
DEFAULT_REALTIME = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58}
READY, DONE = 1, 2
#: dashboard commands whose answer does not depend on the controller's state
_DASHBOARD_FIXED = {
    "polyscopeversion": POLYSCOPE, "get serial number": SERIAL, "get robot model": "UR5",
    "is in remote control": "true", "robotmode": "Robotmode: RUNNING",
    "play": "Failed to execute: Play",          # no program loaded from a file
    "close safety popup": "closing safety popup", "close popup": "closing popup",
    "power on": "Powering on", "brake release": "Brake releasing",
}
#: bit offset of each digital-output group in actual_digital_output_bits
DO_SHIFT = {"standard": 0, "configurable": 8, "tool": 16}
#: the emulated gripper's closing time: its object-detected input rises this long after closing
GRIP_CLOSE_S = 0.15

UR_MAX_SPEED = 3.14
UR_MAX_ACCEL = 40.0
#: the UR5 home pose the fake starts in unless told otherwise [rad]
HOME_Q = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)


@dataclass
class _RtdeClient:
    sock: socket.socket
    peer: str
    outputs: list[str] = field(default_factory=list)
    out_struct: struct.Struct | None = None
    period_ticks: int = 1
    inputs: dict[int, tuple[list[str], struct.Struct | None]] = field(default_factory=dict)
    started: bool = False
    alive: bool = True
    lock: threading.Lock = field(default_factory=threading.Lock)


class FakeURController:
    """One fake UR controller serving on ``host`` (see the module docstring).

    ``start()`` binds every port (raises ``OSError`` naming the port when one is taken) and
    starts the threads; ``stop()`` closes everything. State is read with :meth:`snapshot`.
    """

    def __init__(self, host: str = "127.0.0.2", *, q0: Sequence[float] = HOME_Q,
                 dt: float = 0.002, ports: Sequence[int] = rp.UR_PORTS,
                 gripper: tuple[str, int, int] | None = None) -> None:
        self.host = host
        self.do_bits = 0
        self.gripper = gripper                    # (output kind, pin, object-detected DI)
        self._grip_since: float | None = None     # tick time its output closed
        self.slipped = False
        self.dt = dt
        self.ports = tuple(ports)
        self._lock = threading.RLock()
        self.q = np.array(q0, dtype=float)
        self.qd = np.zeros(6)
        self.in_int = [0] * 48
        self.in_double = [0.0] * 48
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self._owner: dict[str, int] = {}          # input register -> client id
        self.runtime_state = STOPPED
        self.script_running = False
        self.executing = False
        self.realtime = set(DEFAULT_REALTIME)
        self.servoing = False
        self.servo_target = self.q.copy()
        self.servo_lookahead = 0.1
        self.servo_gain = 300.0
        self.decel = 10.0
        self.protective_stopped = False
        self.watchdog_hz: float | None = None
        self._last_kick = 0.0
        self.silent = False
        self.dropped = False
        self.events: list[tuple[float, str]] = []
        self.unsupported: dict[int, int] = {}
        self.servoj_count = 0
        self.kicks = 0
        self.scripts = 0
        self._clients: dict[int, _RtdeClient] = {}
        self._other_socks: list[socket.socket] = []
        self._listeners: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._tick = 0
        self._next_id = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> FakeURController:
        for port in self.ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((self.host, port))
            except OSError as exc:
                s.close()
                self.stop()
                raise OSError(exc.errno, f"cannot listen on {self.host}:{port}: "
                                         f"{exc.strerror}") from None
            s.listen(8)
            self._listeners.append(s)
            handler = {rp.RTDE_PORT: self._serve_rtde,
                       rp.DASHBOARD_PORT: self._serve_dashboard}.get(port, self._serve_script)
            self._spawn(self._accept, s, handler, name=f"fake-ur-{port}")
        self._spawn(self._run_ticks, name="fake-ur-ticks")
        self._event("started")
        return self

    def stop(self) -> None:
        self._stop.set()
        self._close_all(listeners=True)
        for th in self._threads:
            if th is not threading.current_thread():
                th.join(timeout=2.0)

    def __enter__(self) -> FakeURController:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def _spawn(self, fn: Callable, *args: Any, name: str) -> None:
        th = threading.Thread(target=fn, args=args, name=name, daemon=True)
        th.start()
        self._threads.append(th)

    def _close_all(self, *, listeners: bool) -> None:
        with self._lock:
            socks = [c.sock for c in self._clients.values()] + self._other_socks
            if listeners:
                socks += self._listeners
            for c in self._clients.values():
                c.alive = False
            self._clients.clear()
            self._owner.clear()
            self._other_socks = []
        for s in socks:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def _event(self, what: str) -> None:
        self.events.append((round(time.monotonic() - self._t0, 4), what))
        log.info("fake UR %s: %s", self.host, what)

    # ------------------------------------------------------------------ faults
    def protective_stop(self) -> None:
        """A protective stop: the arm stops, the program pauses; latched until unlocked."""
        with self._lock:
            self._protective_stop_locked()

    def _protective_stop_locked(self) -> None:
        if self.protective_stopped:
            return
        self.protective_stopped = True
        self.servoing = False
        self.servo_target = self.q.copy()
        if self.script_running:
            self.script_running = False
            self.runtime_state = PAUSED
        self._event("protective stop")

    def go_silent(self) -> None:
        """Keep every connection open but answer and send nothing any more (a hung peer)."""
        self.silent = True
        self._event("silent")

    def drop_links(self) -> None:
        """Close every connection and refuse new ones (a lost link)."""
        self.dropped = True
        self._event("links dropped")
        self._close_all(listeners=True)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"q": self.q.copy(), "qd": self.qd.copy(), "runtime_state": self.runtime_state,
                    "script_running": self.script_running, "servoing": self.servoing,
                    "protective_stopped": self.protective_stopped,
                    "watchdog_hz": self.watchdog_hz, "servoj": self.servoj_count,
                    "kicks": self.kicks, "scripts": self.scripts,
                    "events": [e for _, e in self.events], "unsupported": dict(self.unsupported),
                    "clients": len(self._clients)}

    # ------------------------------------------------------------------ accept
    def _accept(self, lsock: socket.socket, handler: Callable) -> None:
        while not self._stop.is_set():
            try:
                conn, addr = lsock.accept()
            except OSError:
                return
            if self.dropped:
                conn.close()
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._spawn(handler, conn, f"{addr[0]}:{addr[1]}", name="fake-ur-conn")

    def _hold_if_silent(self) -> None:
        while self.silent and not self._stop.is_set():
            time.sleep(0.05)

    # ------------------------------------------------------------------ dashboard
    def _dashboard_answer(self, line: str) -> str | None:
        cmd = line.strip()
        low = cmd.lower()
        fixed = _DASHBOARD_FIXED.get(low)
        if fixed is not None:
            return fixed
        with self._lock:
            if low == "safetystatus" or low == "safetymode":
                word = "PROTECTIVE_STOP" if self.protective_stopped else "NORMAL"
                return f"{'Safetystatus' if low == 'safetystatus' else 'Safetymode'}: {word}"
            if low == "programstate":
                return ("PLAYING" if self.script_running else
                        "PAUSED" if self.runtime_state == PAUSED else "STOPPED") + " rtde_control"
            if low == "running":
                return f"Program running: {'true' if self.script_running else 'false'}"
            if low == "stop":
                self._end_script("stopped from the dashboard")
                return "Stopped"
            if low == "pause":
                if self.script_running:
                    self.script_running = False
                    self.runtime_state = PAUSED
                    self.servoing = False
                return "Pausing program"
            if low == "unlock protective stop":
                if self.protective_stopped:
                    self.protective_stopped = False
                    self._event("protective stop unlocked from the dashboard")
                return "Protective stop releasing"
            if low == "quit":
                return None
        return f"could not understand: '{cmd}'"

    def _serve_dashboard(self, conn: socket.socket, peer: str) -> None:
        with self._lock:
            self._other_socks.append(conn)
        try:
            self._hold_if_silent()
            conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
            buf = b""
            while not self._stop.is_set():
                chunk = conn.recv(1024)
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    self._hold_if_silent()
                    ans = self._dashboard_answer(line.decode("utf-8", "replace"))
                    if ans is None:
                        conn.sendall(b"Disconnected\n")
                        return
                    conn.sendall(ans.encode() + b"\n")
        except OSError:
            return
        finally:
            conn.close()

    # ------------------------------------------------------------------ script ports
    def _serve_script(self, conn: socket.socket, peer: str) -> None:
        """Collect an uploaded program; a complete ``def ...: ... end`` runs (emulated)."""
        with self._lock:
            self._other_socks.append(conn)
        buf = ""
        try:
            while not self._stop.is_set():
                chunk = conn.recv(65536)
                if not chunk:
                    return
                buf += chunk.decode("utf-8", "replace")
                while True:
                    prog = _complete_program(buf)
                    if prog is None:
                        break
                    buf = buf[len(prog):]
                    self._run_program(prog)
        except OSError:
            return
        finally:
            conn.close()

    def _run_program(self, prog: str) -> None:
        head = prog.lstrip().split("\n", 1)[0]
        if "rtde_control" not in head:
            self._event(f"program ignored (not ur_rtde's control script): {head[:40]!r}")
            return
        rt = rp.realtime_commands(prog)
        with self._lock:
            if self.protective_stopped:
                self._event("program refused: protective stop")
                return
            self.realtime = rt if rt else set(DEFAULT_REALTIME)
            self.scripts += 1
            self.script_running = True
            self.executing = False
            self.runtime_state = PLAYING
            self.watchdog_hz = None
            self.servoing = False
            self.out_int[0] = READY
        self._event("rtde_control script running")

    def _end_script(self, why: str) -> None:
        with self._lock:
            if not self.script_running and self.runtime_state == STOPPED:
                return
            self.script_running = False
            self.runtime_state = STOPPED
            self.servoing = False
            self.watchdog_hz = None
            self.executing = False
        self._event(f"script ended: {why}")

    # ------------------------------------------------------------------ RTDE
    def _serve_rtde(self, conn: socket.socket, peer: str) -> None:
        with self._lock:
            cid = self._next_id
            self._next_id += 1
            client = _RtdeClient(conn, peer)
            self._clients[cid] = client
        try:
            while not self._stop.is_set() and client.alive:
                kind, body = rp.read_package(conn)
                self._hold_if_silent()
                if not client.alive:
                    return
                reply = self._rtde_request(cid, client, kind, body)
                if reply is not None:
                    with client.lock:
                        conn.sendall(reply)
        except (OSError, ConnectionError, rp.ProtocolError, struct.error):
            return
        finally:
            with self._lock:
                client.alive = False
                self._clients.pop(cid, None)
                for reg in [r for r, o in self._owner.items() if o == cid]:
                    del self._owner[reg]
            conn.close()

    def _rtde_request(self, cid: int, c: _RtdeClient, kind: int, body: bytes) -> bytes | None:
        log.debug("rtde %s: %s %r", c.peer, kind, body[:60])
        if kind == rp.REQUEST_PROTOCOL_VERSION:
            version = struct.unpack(">H", body[:2])[0] if len(body) >= 2 else 0
            return rp.pack(kind, bytes([1 if version in (1, 2) else 0]))
        if kind == rp.GET_URCONTROL_VERSION:
            return rp.pack(kind, struct.pack(">4I", *CONTROLLER_VERSION))
        if kind == rp.SETUP_OUTPUTS:
            freq = struct.unpack(">d", body[:8])[0]
            names = rp.split_names(body[8:])
            types = [rp.OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            if "NOT_FOUND" not in types and names:
                c.outputs = names
                c.out_struct = rp.recipe_struct(types)
                c.period_ticks = max(1, round(1.0 / (max(freq, 1.0) * self.dt)))
            return rp.pack(kind, bytes([1]) + ",".join(types).encode())
        if kind == rp.SETUP_INPUTS:
            names = rp.split_names(body)
            with self._lock:
                types = []
                for n in names:
                    t = rp.INPUT_TYPES.get(n, "NOT_FOUND")
                    if t != "NOT_FOUND" and self._owner.get(n, cid) != cid:
                        t = "IN_USE"
                    types.append(t)
                rid = len(c.inputs) + 1
                ok = all(t not in ("NOT_FOUND", "IN_USE") for t in types) and names
                c.inputs[rid] = (names, rp.recipe_struct(types) if ok else None)
                if ok:
                    for n in names:
                        self._owner[n] = cid
            return rp.pack(kind, bytes([rid if ok else 0]) + ",".join(types).encode())
        if kind == rp.START:
            c.started = c.out_struct is not None
            return rp.pack(kind, bytes([1 if c.started else 0]))
        if kind == rp.PAUSE:
            c.started = False
            return rp.pack(kind, bytes([1]))
        if kind == rp.DATA_PACKAGE:
            self._data_package(c, body)
            return None
        if kind == rp.TEXT_MESSAGE:
            return None
        return None  # unknown package types are ignored, as a controller does

    def _data_package(self, c: _RtdeClient, body: bytes) -> None:
        if not body:
            return
        recipe = c.inputs.get(body[0])
        if recipe is None or recipe[1] is None or len(body) - 1 != recipe[1].size:
            return  # a package for an unknown or refused recipe: dropped
        names, st = recipe
        values = st.unpack(body[1:])
        with self._lock:
            vals = dict(zip(names, values, strict=True))
            for kind, shift in DO_SHIFT.items():
                if f"{kind}_digital_output_mask" in vals:
                    self._set_outputs(kind, shift, int(vals[f"{kind}_digital_output_mask"]),
                                      int(vals.get(f"{kind}_digital_output", 0)))
            for n, v in vals.items():
                if n.startswith("input_int_register_"):
                    self.in_int[int(n.rsplit("_", 1)[1])] = int(v)
                elif n.startswith("input_double_register_"):
                    self.in_double[int(n.rsplit("_", 1)[1])] = float(v)
            if "input_int_register_0" in names:
                self._last_kick = time.monotonic()
                self.kicks += 1

    def _set_outputs(self, kind: str, shift: int, mask: int, value: int) -> None:
        width = 2 if kind == "tool" else 8
        for pin in range(width):
            if mask >> pin & 1:
                bit = 1 << (shift + pin)
                new = bool(value >> pin & 1)
                if bool(self.do_bits & bit) != new:
                    self.do_bits = (self.do_bits | bit) if new else (self.do_bits & ~bit)
                    self._event(f"digital out {kind} {pin} = {int(new)}")
                    if self.gripper is not None and self.gripper[:2] == (kind, pin):
                        self._grip_since = self._tick * self.dt if new else None
                        self.slipped = False

    def slip(self) -> None:
        """The emulated gripper's object falls out (its object-detected input drops)."""
        with self._lock:
            self.slipped = True
            self._event("gripper: the object slipped")

    def di_bits(self) -> int:
        if self.gripper is None or self._grip_since is None or self.slipped:
            return 0
        held = self._tick * self.dt - self._grip_since >= GRIP_CLOSE_S
        return (1 << self.gripper[2]) if held else 0

    # ------------------------------------------------------------------ 500 Hz loop
    def _run_ticks(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now < next_t:
                time.sleep(next_t - now)
            elif now - next_t > 0.05:
                next_t = now  # fell far behind (machine busy): resynchronise
            next_t += self.dt
            try:
                self._script_cycle()
                self._plant(self.dt)
                self._send_outputs()
            except Exception:  # pragma: no cover - a bug here must not kill the fake silently
                log.exception("fake UR %s: tick failed", self.host)
            self._tick += 1

    def _script_cycle(self) -> None:
        with self._lock:
            if self.watchdog_hz and self.script_running and (
                    time.monotonic() - self._last_kick > 1.0 / self.watchdog_hz):
                self._end_script("watchdog expired")
                return
            if not self.script_running:
                return
            cmd = self.in_int[0]
            if cmd in self.realtime:
                self._process(cmd)
                self.out_int[0] = READY
            elif cmd == CMD_NONE:
                self.executing = False
                self.out_int[0] = READY
            elif not self.executing:
                self.executing = True
                if self._process(cmd):
                    self.out_int[0] = DONE

    def _process(self, cmd: int) -> bool:
        """One command of ur_rtde's control script; False when it ends the script."""
        d = self.in_double
        if cmd == CMD_SERVOJ:
            target = np.array(d[0:6])
            if np.all(np.isfinite(target)):
                self.servo_target = target
                self.servo_lookahead = min(max(d[9], 0.03), 0.2)
                self.servo_gain = min(max(d[10], 100.0), 2000.0)
                self.servoing = True
                self.servoj_count += 1
        elif cmd == CMD_SERVO_STOP or cmd in (CMD_STOPJ, CMD_STOPL):
            self.servoing = False
            self.decel = max(d[0], 0.1)
            self._event("servo stop" if cmd == CMD_SERVO_STOP else "stop")
        elif cmd == CMD_SET_WATCHDOG:
            self.watchdog_hz = float(d[0]) if d[0] > 0 else None
            self._last_kick = time.monotonic()
            self._event(f"watchdog armed at {d[0]:g} Hz")
        elif cmd == CMD_PROTECTIVE_STOP:
            self._protective_stop_locked()
        elif cmd == CMD_STOP_SCRIPT:
            self._end_script("stop script command")
            return False
        else:
            self.unsupported[cmd] = self.unsupported.get(cmd, 0) + 1
        return True

    def _plant(self, dt: float) -> None:
        with self._lock:
            if self.servoing and not self.protective_stopped:
                tau = self.servo_lookahead / 4.0 * 300.0 / self.servo_gain
                v_des = np.clip((self.servo_target - self.q) / max(tau, dt), -UR_MAX_SPEED,
                                UR_MAX_SPEED)
                dv = np.clip(v_des - self.qd, -UR_MAX_ACCEL * dt, UR_MAX_ACCEL * dt)
            else:
                decel = UR_MAX_ACCEL if self.protective_stopped else self.decel
                dv = np.clip(-self.qd, -decel * dt, decel * dt)
            self.qd += dv
            self.q += self.qd * dt

    def _values(self, names: list[str]) -> list[Any]:
        out: list[Any] = []
        running = self.script_running
        for n in names:
            if n == "timestamp":
                out.append(self._tick * self.dt)
            elif n == "actual_q":
                out.extend(self.q.tolist())
            elif n == "actual_qd":
                out.extend(self.qd.tolist())
            elif n == "target_q":
                out.extend((self.servo_target if self.servoing else self.q).tolist())
            elif n == "runtime_state":
                out.append(self.runtime_state)
            elif n == "robot_status_bits":
                out.append(1 | (2 if running else 0))
            elif n == "safety_status_bits":
                out.append((1 << PROTECTIVE_STOP_BIT) if self.protective_stopped
                           else (1 << NORMAL_MODE_BIT))
            elif n == "safety_mode" or n == "safety_status":
                out.append(SAFETY_PROTECTIVE_STOP if self.protective_stopped else SAFETY_NORMAL)
            elif n == "robot_mode":
                out.append(ROBOT_MODE_RUNNING)
            elif n == "joint_mode":
                out.extend([JOINT_RUNNING_MODE] * 6)
            elif n in ("speed_scaling", "target_speed_fraction"):
                out.append(1.0)
            elif n == "actual_digital_output_bits":
                out.append(self.do_bits)
            elif n == "actual_digital_input_bits":
                out.append(self.di_bits())
            elif n.startswith("output_int_register_"):
                out.append(self.out_int[int(n.rsplit("_", 1)[1])])
            elif n.startswith("output_double_register_"):
                out.append(self.out_double[int(n.rsplit("_", 1)[1])])
            elif n.startswith("input_int_register_"):
                out.append(self.in_int[int(n.rsplit("_", 1)[1])])
            elif n.startswith("input_double_register_"):
                out.append(self.in_double[int(n.rsplit("_", 1)[1])])
            else:
                t = rp.OUTPUT_TYPES[n]
                width = {"VECTOR6D": 6, "VECTOR3D": 3, "VECTOR6INT32": 6}.get(t, 1)
                out.extend([0] * width if "INT" in t else [0.0] * width)
        return out

    def _send_outputs(self) -> None:
        if self.silent:
            return
        with self._lock:
            clients = [c for c in self._clients.values() if c.started and c.alive]
            packets = []
            for c in clients:
                if self._tick % c.period_ticks == 0 and c.out_struct is not None:
                    payload = bytes([1]) + c.out_struct.pack(*self._values(c.outputs))
                    packets.append((c, rp.pack(rp.DATA_PACKAGE, payload)))
        for c, pkt in packets:
            try:
                with c.lock:
                    c.sock.sendall(pkt)
            except OSError:
                c.alive = False


def _complete_program(buf: str) -> str | None:
    """The first complete top-level program in ``buf`` (``def NAME(): ... end`` at column 0),
    or None while it is still arriving."""
    start = buf.find("def ")
    if start < 0:
        return None
    lines = buf[start:].split("\n")
    n = len(buf[:start])
    for i, line in enumerate(lines):
        n += len(line) + 1
        if i > 0 and line.rstrip() == "end":
            return buf[:n]
    return None


def serve(host: str, *, q0: Sequence[float] = HOME_Q, install_signals: bool = True,
          gripper: tuple[str, int, int] | None = None) -> int:
    """``dvmc fake-ur --host ADDR``: serve until SIGINT/SIGTERM (SIGUSR1: protective stop,
    SIGUSR2: go silent, SIGHUP: the gripper's object slips). Returns an exit status."""
    import signal

    if not log.handlers and not logging.getLogger().handlers:
        handler = logging.StreamHandler(sys.stdout)
        handler.setFormatter(logging.Formatter("%(asctime)s %(message)s"))
        log.addHandler(handler)
    log.setLevel(logging.INFO)
    from dvmc.hardware.driver import raise_priority

    raise_priority()
    fake = FakeURController(host, q0=q0, gripper=gripper)
    fake.start()
    done = threading.Event()
    if install_signals:
        signal.signal(signal.SIGTERM, lambda *_: done.set())
        signal.signal(signal.SIGINT, lambda *_: done.set())
        signal.signal(signal.SIGUSR1, lambda *_: fake.protective_stop())
        signal.signal(signal.SIGUSR2, lambda *_: fake.go_silent())
        signal.signal(signal.SIGHUP, lambda *_: fake.slip())
    print(f"fake UR controller on {host}: dashboard {rp.DASHBOARD_PORT}, script "
          f"{'/'.join(map(str, rp.SCRIPT_PORTS))}, RTDE {rp.RTDE_PORT} (Ctrl-C to stop)",
          flush=True)
    try:
        while not done.wait(0.5):
            pass
    finally:
        fake.stop()
    return 0


__all__ = ["FakeURController", "HOME_Q", "serve"]
