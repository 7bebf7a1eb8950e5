"""Agent identities: one type for "robot 3" and "human 1", wherever they are written.

An agent of a run is a robot or a human (a simulated or recorded hand), numbered from 0. It is
named ``robot/<n>`` or ``human/<n>`` everywhere a name is needed — message fields (``Claim.
agent_id``, ``Hello.name``), topic keys (``…/state/robot/2``), the ``source`` column of
``events.csv``, the keys of ``summary.json`` — and by its number ``n`` where the kind is implied
(``RobotState.robot_id``, ``HandObservation.human_id``, scenario ``id`` fields).

:class:`AgentId` is that name as a ``str`` subclass: it compares, hashes, sorts (claims break
ties by agent id in string order), serialises and travels exactly as the plain string does, and
adds :attr:`~AgentId.kind` and :attr:`~AgentId.num`, so nothing re-parses ``"robot/3"`` by hand.
The world's per-block holder array stores an agent as one integer (:meth:`AgentId.code`: the
robot number, or ``-HUMAN_CODE_OFFSET - n`` for human ``n``; -1 is nobody).
"""

from __future__ import annotations

import re
from enum import StrEnum
from typing import Any

from dvmc.errors import ConfigError

#: an agent name: ``robot/<n>`` or ``human/<n>``, ``n`` a decimal without leading zeros
AGENT_ID_PATTERN = r"(robot|human)/(0|[1-9][0-9]{0,8})"
_AGENT_ID = re.compile(AGENT_ID_PATTERN)
#: human ``n`` is held in the world's holder array as ``-HUMAN_CODE_OFFSET - n``
HUMAN_CODE_OFFSET = 1000


class AgentKind(StrEnum):
    ROBOT = "robot"
    HUMAN = "human"


class AgentId(str):
    """``robot/<n>`` or ``human/<n>`` (module doc). ``AgentId("robot/3")`` validates a name
    (:class:`~dvmc.errors.ConfigError` naming it otherwise); :meth:`robot` / :meth:`human` build
    one from a number; :meth:`parse` returns ``None`` for names that are not agents (``world``,
    ``perception/1``)."""

    __slots__ = ()

    def __new__(cls, value: Any) -> AgentId:
        if isinstance(value, AgentId):
            return value
        if not isinstance(value, str) or _AGENT_ID.fullmatch(value) is None:
            raise ConfigError("agent_id", value, "must be robot/<n> or human/<n>")
        return super().__new__(cls, value)

    @classmethod
    def robot(cls, n: int) -> AgentId:
        return cls(f"{AgentKind.ROBOT.value}/{int(n)}")

    @classmethod
    def human(cls, n: int) -> AgentId:
        return cls(f"{AgentKind.HUMAN.value}/{int(n)}")

    @classmethod
    def parse(cls, value: Any) -> AgentId | None:
        """``value`` as an :class:`AgentId`, or ``None`` if it names no agent."""
        try:
            return cls(value)
        except ConfigError:
            return None

    @classmethod
    def from_code(cls, code: int) -> AgentId:
        """The inverse of :attr:`code` (``code`` ≠ -1)."""
        c = int(code)
        if c >= 0:
            return cls.robot(c)
        if c <= -HUMAN_CODE_OFFSET:
            return cls.human(-HUMAN_CODE_OFFSET - c)
        raise ConfigError("code", code, "is no agent's (robot n >= 0, human n <= -1000)")

    @property
    def kind(self) -> AgentKind:
        return AgentKind(self.split("/", 1)[0])

    @property
    def num(self) -> int:
        return int(self.split("/", 1)[1])

    @property
    def is_robot(self) -> bool:
        return self.startswith("robot/")

    @property
    def code(self) -> int:
        """One integer for the world's holder array: ``n`` for a robot, ``-1000 - n`` for a
        human (:data:`HUMAN_CODE_OFFSET`)."""
        n = self.num
        return n if self.is_robot else -HUMAN_CODE_OFFSET - n
