"""The RTDE wire protocol (protocol version 2), as Universal Robots' RTDE guide defines it.

Used by the project's fake controller (:mod:`dvmc.hardware.fake_ur`) and by the connection
guard of the driver (:func:`probe`), never by the driver's data path (that is ``ur_rtde``).

Every package is ``uint16 size`` (header included, big-endian), ``uint8 type``, payload:

======  ====  ==========================================  ==========================================
type    char  client → controller                          controller → client
======  ====  ==========================================  ==========================================
86      V     ``uint16`` requested protocol version        ``uint8`` accepted (1) or not (0)
118     v     (empty)                                      ``uint32`` major, minor, bugfix, build
77      M     (v2) text message                            ``uint8`` len, text, ``uint8`` len,
                                                           source, ``uint8`` warning level
79      O     ``double`` frequency, names ``a,b,c``        ``uint8`` recipe id, types ``T1,T2,...``
                                                           (``NOT_FOUND`` for an unknown name)
73      I     names ``a,b,c``                              ``uint8`` recipe id, types (``IN_USE``
                                                           when another client owns a register)
85      U     ``uint8`` input recipe id, values            ``uint8`` output recipe id, values
83      S     (empty)                                      ``uint8`` accepted
80      P     (empty)                                      ``uint8`` accepted
======  ====  ==========================================  ==========================================

Values are packed big-endian in recipe order with the guide's types (``DOUBLE`` ``>d``,
``UINT32`` ``>I``, ``INT32`` ``>i``, ``UINT64`` ``>Q``, ``UINT8`` ``>B``, ``BOOL`` ``>?``,
``VECTOR3D`` ``>3d``, ``VECTOR6D`` ``>6d``, ``VECTOR6INT32`` ``>6i``, ``VECTOR6UINT32``
``>6I``).
"""

from __future__ import annotations

import re
import socket
import struct
import time

REQUEST_PROTOCOL_VERSION = 86
GET_URCONTROL_VERSION = 118
TEXT_MESSAGE = 77
DATA_PACKAGE = 85
SETUP_OUTPUTS = 79
SETUP_INPUTS = 73
START = 83
PAUSE = 80

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORTS = (30001, 30002, 30003)
#: every TCP port a UR controller serves that ``ur_rtde`` (or a user) talks to
UR_PORTS = (DASHBOARD_PORT, *SCRIPT_PORTS, RTDE_PORT)

TYPE_FORMATS = {
    "DOUBLE": "d", "UINT32": "I", "INT32": "i", "UINT64": "Q", "UINT8": "B", "BOOL": "?",
    "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I",
}

_V6D = ("target_q target_qd target_qdd target_current target_moment actual_q actual_qd "
        "actual_qdd actual_current actual_moment joint_control_output actual_TCP_pose "
        "actual_TCP_speed actual_TCP_force target_TCP_pose target_TCP_speed joint_temperatures "
        "actual_joint_voltage ft_raw_wrench payload_inertia actual_current_window "
        "target_current_window elbow_position elbow_velocity").split()
_DOUBLE = ("timestamp actual_execution_time speed_scaling target_speed_fraction actual_momentum "
           "actual_main_voltage actual_robot_voltage actual_robot_current standard_analog_input0 "
           "standard_analog_input1 standard_analog_output0 standard_analog_output1 payload "
           "tool_analog_input0 tool_analog_input1 tool_output_voltage tool_output_current "
           "tool_temperature tcp_force_scalar io_current").split()
_INT32 = "robot_mode safety_mode safety_status tool_mode".split()
_UINT32 = ("runtime_state robot_status_bits safety_status_bits output_bit_registers0_to_31 "
           "output_bit_registers32_to_63 analog_io_types").split()
_UINT64 = "actual_digital_input_bits actual_digital_output_bits".split()

#: output variables (controller → client) this controller serves, with their RTDE types
OUTPUT_TYPES: dict[str, str] = {
    **{n: "VECTOR6D" for n in _V6D}, **{n: "DOUBLE" for n in _DOUBLE},
    **{n: "INT32" for n in _INT32}, **{n: "UINT32" for n in _UINT32},
    **{n: "UINT64" for n in _UINT64},
    "joint_mode": "VECTOR6INT32", "actual_tool_accelerometer": "VECTOR3D",
    "payload_cog": "VECTOR3D",
    **{f"output_int_register_{i}": "INT32" for i in range(48)},
    **{f"output_double_register_{i}": "DOUBLE" for i in range(48)},
    **{f"input_int_register_{i}": "INT32" for i in range(48)},
    **{f"input_double_register_{i}": "DOUBLE" for i in range(48)},
}

#: input variables (client → controller) this controller accepts, with their RTDE types
INPUT_TYPES: dict[str, str] = {
    **{f"input_int_register_{i}": "INT32" for i in range(48)},
    **{f"input_double_register_{i}": "DOUBLE" for i in range(48)},
    **{f"input_bit_register_{i}": "BOOL" for i in range(64, 128)},
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
    "speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8", "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8", "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE",
    "external_force_torque": "VECTOR6D",
}


class ProtocolError(Exception):
    """A malformed RTDE package."""


def recipe_struct(types: list[str]) -> struct.Struct:
    """The big-endian struct of one data package's values for these RTDE types."""
    return struct.Struct(">" + "".join(TYPE_FORMATS[t] for t in types))


def pack(kind: int, payload: bytes = b"") -> bytes:
    """One package: ``uint16 size, uint8 type, payload``."""
    return struct.pack(">HB", 3 + len(payload), kind) + payload


def read_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("connection closed")
        buf += chunk
    return bytes(buf)


def read_package(sock: socket.socket) -> tuple[int, bytes]:
    """Read one package; returns ``(type, payload)``."""
    size, kind = struct.unpack(">HB", read_exact(sock, 3))
    if size < 3:
        raise ProtocolError(f"package size {size} < 3")
    return kind, read_exact(sock, size - 3)


def split_names(payload: bytes) -> list[str]:
    return [n for n in payload.decode("ascii", "replace").strip().split(",") if n]


class ProbeError(Exception):
    """The controller at an address did not answer as a UR controller does (see :func:`probe`)."""


def probe(host: str, timeout_s: float = 2.0) -> tuple[int, int, int, int]:
    """Check within ``timeout_s`` that ``host`` answers like a UR controller, before ``ur_rtde``
    (which can block without a timeout) is let near it.

    Dashboard server (29999): connect and read its greeting line. RTDE (30004): connect,
    request protocol version 2 and the controller version. Returns the controller version
    ``(major, minor, bugfix, build)``; raises :class:`ProbeError` naming the port and what was
    missing (nothing listening, no answer within the timeout, a wrong answer).
    """
    deadline = time.monotonic() + timeout_s

    def left() -> float:
        rest = deadline - time.monotonic()
        if rest <= 0:
            raise TimeoutError
        return rest

    def connect(port: int) -> socket.socket:
        try:
            s = socket.create_connection((host, port), timeout=left())
        except TimeoutError:
            raise ProbeError(f"{host}:{port}: no connection within {timeout_s:g} s "
                             "(wrong address, or the robot is off or unreachable)") from None
        except OSError as exc:
            raise ProbeError(f"{host}:{port}: {exc.strerror or exc} (nothing listening: "
                             "wrong address, or the controller is not running)") from None
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return s

    silent = (f"accepted the connection but did not answer within {timeout_s:g} s (not a UR "
              "controller, or a controller that hangs)")
    stage = DASHBOARD_PORT
    try:
        with connect(DASHBOARD_PORT) as s:
            s.settimeout(left())
            line = b""
            while not line.endswith(b"\n"):
                chunk = s.recv(256)
                if not chunk:
                    raise ProbeError(f"{host}:{DASHBOARD_PORT}: closed the connection "
                                     "without the dashboard greeting")
                line += chunk
        stage = RTDE_PORT
        with connect(RTDE_PORT) as s:
            s.settimeout(left())
            s.sendall(pack(REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)))
            kind, body = read_package(s)
            if kind != REQUEST_PROTOCOL_VERSION or not body or not body[0]:
                raise ProbeError(f"{host}:{RTDE_PORT}: RTDE protocol version 2 refused")
            s.settimeout(left())
            s.sendall(pack(GET_URCONTROL_VERSION))
            kind, body = read_package(s)
            if kind != GET_URCONTROL_VERSION or len(body) < 16:
                raise ProbeError(f"{host}:{RTDE_PORT}: no controller version in the answer")
            return struct.unpack(">4I", body[:16])
    except TimeoutError:
        raise ProbeError(f"{host}:{stage}: {silent}") from None
    except (ConnectionError, ProtocolError, struct.error) as exc:
        raise ProbeError(f"{host}: not a UR controller answer ({exc})") from None


def realtime_commands(script: str) -> set[int] | None:
    """The commands a ``ur_rtde`` control script treats as real-time (processed every cycle
    and answered "ready" at once): read from its main loop's ``if cmd == a or cmd == b ...``."""
    m = re.search(r"if\s+cmd\s*==\s*\d+(?:\s+or\s+cmd\s*==\s*\d+)+\s*:", script)
    if m is None:
        return None
    return {int(x) for x in re.findall(r"\d+", m.group(0))}

