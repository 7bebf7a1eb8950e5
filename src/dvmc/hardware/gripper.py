"""A gripper wired to the UR controller's digital I/O, driven from the agent's status.

Most parallel grippers on UR arms (pneumatic jaws behind a valve, electric grippers in their
I/O mode) take one *close* signal and give back an optional *object detected* signal. dvmc
drives them through ``ur_rtde``'s I/O interface (``RTDEIOInterface``, a second RTDE client):

* **Command.** The jaws are closed while the agent's published status is ``grasping`` or
  ``holding`` and open otherwise (the same rule as the MuJoCo world's gripper): the close
  signal goes out when the agent, in its grasp dwell at the grasp point, has its tool at rest
  (status ``grasping``; the dwell then lasts at least ``grip_time_s``, 0.3 s, which covers the
  jaws' own closing time, 0.1-0.3 s for common grippers), the open signal likewise in its
  release dwell (:class:`dvmc.task.PickPlaceSequence`, "Settling"); at the
  start the jaws are opened (the agents start
  empty-handed), so the gripper is in a known state. The signal is a tool-flange output
  (``output = "tool"``, pins 0-1) or a cabinet output (``"standard"``, pins 0-7),
  ``close_high`` giving the level that closes.
* **Faults.** After a latched fault (protective stop, lost link) and at the end of the run
  the bridge does not touch the gripper: a stopped arm keeps what it holds rather than drop it
  over the table or a person's hand. Open it by hand once the cell is safe.
* **Reading.** With ``object_input = N`` (a cabinet digital input wired to the gripper's
  object-detected output) the bridge publishes a :class:`~dvmc.messages.GripperState` every
  ``READING_EVERY`` cycles, mapped onto the jaw-width convention the agents read: open →
  ``open_width_m``; closed on an object → ``object_width_m`` (the block's 3 cm); closed on
  nothing → 0. An agent whose gripper reads closed and empty while it holds a block knows the
  block was lost (as in the MuJoCo world). Without ``object_input`` no reading is published and
  the agents assume every grasp holds, as in the kinematic simulation.

``HARDWARE.toml``::

    [gripper]                 # every arm (per-arm: gripper = { pin = 1 } in its [[arm]])
    output = "tool"           # "tool" (flange, pins 0-1) | "standard" (cabinet, pins 0-7)
    pin = 0
    close_high = true
    object_input = 2          # optional: cabinet DI with the gripper's object-detected signal
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dvmc.errors import ConfigError, check_positive
from dvmc.messages import Status

#: statuses during which the jaws are closed (the MuJoCo world uses the same rule)
CLOSED_WHILE = frozenset({Status.GRASPING, Status.HOLDING})
#: a reading every this many 2 ms cycles (50 Hz)
READING_EVERY = 10
OUTPUT_PINS = {"tool": 2, "standard": 8}


@dataclass(frozen=True)
class GripperConfig:
    output: str = "tool"
    pin: int = 0
    close_high: bool = True
    object_input: int | None = None
    object_high: bool = True
    open_width_m: float = 0.085
    object_width_m: float = 0.03

    def __post_init__(self) -> None:
        if self.output not in OUTPUT_PINS:
            raise ConfigError("output", self.output, "must be 'tool' or 'standard'")
        n = OUTPUT_PINS[self.output]
        if isinstance(self.pin, bool) or not isinstance(self.pin, int) or not 0 <= self.pin < n:
            raise ConfigError("pin", self.pin, f"must be an integer 0-{n - 1} for a "
                              f"{self.output} output")
        for name in ("close_high", "object_high"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, getattr(self, name), "must be true or false")
        oi = self.object_input
        if oi is not None and (isinstance(oi, bool) or not isinstance(oi, int)
                               or not 0 <= oi < 8):
            raise ConfigError("object_input", oi, "must be a cabinet digital input 0-7")
        check_positive("open_width_m", self.open_width_m)
        check_positive("object_width_m", self.object_width_m)
        if self.object_width_m >= self.open_width_m:
            raise ConfigError("object_width_m", self.object_width_m,
                              f"must be < open_width_m ({self.open_width_m})")

    @classmethod
    def from_mapping(cls, d: Any, where: str) -> GripperConfig:
        if not isinstance(d, dict):
            raise ConfigError(where, d, "must be a table")
        known = tuple(cls.__dataclass_fields__)
        for k in d:
            if k not in known:
                raise ConfigError(f"{where}.{k}", d[k], f"is not a known key ({', '.join(known)})")
        try:
            return cls(**d)
        except ConfigError as exc:
            raise ConfigError(f"{where}.{exc.field}", exc.value, exc.reason) from None

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def should_close(status: Status) -> bool:
    """The jaws' command for an agent status (see the module docstring)."""
    return status in CLOSED_WHILE


def reading_width(cfg: GripperConfig, closed: bool, object_detected: bool) -> float:
    """The jaw width [m] reported for a digital gripper (see the module docstring)."""
    if not closed:
        return cfg.open_width_m
    return cfg.object_width_m if object_detected else 0.0
