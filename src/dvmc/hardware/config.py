"""``HARDWARE.toml``: which UR arm is which robot, and how each is streamed.

.. code-block:: toml

    connect_timeout_s = 5.0       # a bridge that has not connected by then is killed: error
    start_tolerance_rad = 0.05    # every arm must be this close to its robot's start pose

    [servo]                       # defaults of every arm (dvmc.hardware.driver.ServoConfig)
    lookahead_time_s = 0.1
    gain = 300
    max_speed_rad_s = 1.0

    [gripper]                     # optional: a gripper on the controller's digital I/O
    output = "tool"               # (dvmc.hardware.gripper.GripperConfig): "tool" | "standard"
    pin = 0
    # object_input = 2            # cabinet DI with the gripper's object-detected signal

    [[arm]]
    robot = 1                     # the scenario's robot id
    host = "192.168.1.11"         # the controller's address
    # servo = { gain = 400 }      # per-arm overrides
    # gripper = { pin = 1 }       # per-arm gripper overrides (gripper = false: none)

    [[arm]]
    robot = 2
    host = "192.168.1.12"

Unknown keys are refused, naming them (``arm[1].hots``); so are duplicate robots or hosts.
"""

from __future__ import annotations

import ipaddress
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dvmc.errors import ConfigError, check_positive
from dvmc.hardware.driver import ServoConfig
from dvmc.hardware.gripper import GripperConfig

_HOSTNAME = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                       r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")


@dataclass(frozen=True)
class ArmConfig:
    robot: int
    host: str
    servo: ServoConfig
    gripper: GripperConfig | None = None


@dataclass(frozen=True)
class HardwareConfig:
    arms: tuple[ArmConfig, ...]
    connect_timeout_s: float = 5.0
    start_tolerance_rad: float = 0.05

    def arm(self, robot: int) -> ArmConfig:
        return next(a for a in self.arms if a.robot == robot)


def check_host(field: str, host: Any) -> str:
    if not isinstance(host, str) or not host:
        raise ConfigError(field, host, "must be an IP address or host name")
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    if not _HOSTNAME.match(host) or host.replace(".", "").isdigit():
        raise ConfigError(field, host, "must be an IP address or host name")
    return host


def _check_keys(where: str, d: dict, allowed: tuple[str, ...]) -> None:
    for k in d:
        if k not in allowed:
            raise ConfigError(f"{where}{k}", d[k], f"is not a known key ({', '.join(allowed)})")


def hardware_from_dict(d: dict[str, Any]) -> HardwareConfig:
    _check_keys("", d, ("arm", "servo", "gripper", "connect_timeout_s", "start_tolerance_rad"))
    g_base = d.get("gripper")
    if g_base is not None:
        GripperConfig.from_mapping(g_base, "gripper")
    base = d.get("servo", {})
    if not isinstance(base, dict):
        raise ConfigError("servo", base, "must be a table")
    ServoConfig.from_mapping(base, "servo")
    arms_d = d.get("arm")
    if not isinstance(arms_d, list) or not arms_d:
        raise ConfigError("arm", arms_d, "must be one [[arm]] table per robot (robot, host)")
    arms: list[ArmConfig] = []
    for i, a in enumerate(arms_d, start=1):
        where = f"arm[{i}]."
        if not isinstance(a, dict):
            raise ConfigError(f"arm[{i}]", a, "must be a table")
        _check_keys(where, a, ("robot", "host", "servo", "gripper"))
        for k in ("robot", "host"):
            if k not in a:
                raise ConfigError(f"{where}{k}", None, "is required")
        rid = a["robot"]
        if isinstance(rid, bool) or not isinstance(rid, int) or rid < 1:
            raise ConfigError(f"{where}robot", rid, "must be a robot id >= 1")
        host = check_host(f"{where}host", a["host"])
        over = a.get("servo", {})
        if not isinstance(over, dict):
            raise ConfigError(f"{where}servo", over, "must be a table")
        servo = ServoConfig.from_mapping({**base, **over}, f"arm[{i}].servo")
        if any(x.robot == rid for x in arms):
            raise ConfigError(f"{where}robot", rid, "is given to two arms")
        if any(x.host == host for x in arms):
            raise ConfigError(f"{where}host", host, "is given to two arms")
        arms.append(ArmConfig(rid, host, servo, _arm_gripper(g_base, a.get("gripper"), i)))
    ct = check_positive("connect_timeout_s", d.get("connect_timeout_s", 5.0))
    tol = check_positive("start_tolerance_rad", d.get("start_tolerance_rad", 0.05))
    return HardwareConfig(tuple(arms), ct, tol)


def _arm_gripper(base: dict | None, over: Any, i: int) -> GripperConfig | None:
    """The arm's gripper: the ``[gripper]`` defaults with the arm's overrides (``gripper =
    false``: this arm has none; no ``[gripper]`` and no override: none)."""
    if over is False:
        return None
    if over is None:
        return None if base is None else GripperConfig.from_mapping(base, "gripper")
    if not isinstance(over, dict):
        raise ConfigError(f"arm[{i}].gripper", over, "must be a table or false")
    return GripperConfig.from_mapping({**(base or {}), **over}, f"arm[{i}].gripper")


def load_hardware(path: str | Path) -> HardwareConfig:
    p = Path(path)
    try:
        d = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ConfigError("--hardware", str(p), f"cannot be read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("--hardware", str(p), f"is not valid TOML ({exc})") from None
    return hardware_from_dict(d)
