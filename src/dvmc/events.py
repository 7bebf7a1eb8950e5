"""Run events: one kind enum and one record for everything a run logs as it happens.

Every writer — the world (what physically happened), a robot's agent and its driver (what its
controller decided or noticed), a simulated or replayed participant (what the person did), the
hardware supervisor — appends an :class:`Event`. The run folder keeps them in ``events.csv``,
one row each::

    t,source,kind,details
    1.2340,robot/2,agent_grasped,"{""block"": 5, ""cell"": 3}"

``t`` is the time [s], ``source`` whom the event is about (``robot/<id>``, ``human/<id>``,
``world``, ``perception/<id>``), ``details`` the :attr:`Event.info` mapping as a JSON object.
The ``kind`` column is the :class:`EventKind` prefixed by who logged it (:class:`Origin`):
``placed`` is the world's (the block lies in its cell), ``agent_grasped`` the agent's (its pick
sequence finished the grasp dwell), ``human_rest_end`` the participant model's. The same kind
from two origins is two different facts — the world's ``grasped`` is the block attached to the
gripper, the agent's ``grasped`` the end of its grasp step — so a reader asks for both:
``e.kind is EventKind.GRASPED and e.origin is Origin.WORLD`` (or :meth:`Event.is_`).

:func:`read_events` reads an ``events.csv`` back; a row whose kind is not one of
:class:`EventKind` (under any origin) raises :class:`EventError` naming the row and the kind.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from dvmc.errors import DvmcError, shown

#: the header of ``events.csv``
CSV_HEADER = ("t", "source", "kind", "details")


class EventError(DvmcError, ValueError):
    """An event record (a row of ``events.csv``, an entry of an agent's report) is invalid."""


class EventKind(StrEnum):
    """What happened. Grouped by who logs it; several kinds are logged by more than one."""

    # --- a pick sequence (dvmc.task.sequence): the agent's and the participant's steps
    GRASPED = "grasped"            # grasp dwell over (agent, human); block attached (world)
    RELEASED = "released"          # release dwell over (agent, human)
    DONE = "done"                  # the retreat after a release reached (agent)
    # --- a robot's agent (dvmc.agent)
    PAIR = "pair"                  # a (block, cell) pair chosen (agent, human)
    RESUMED = "resumed"            # a pair taken up again after a yield or back-off
    PARKING = "parking"            # putting a held block down beside the robot
    PUTTING_BACK = "putting_back"  # putting a held block back where it was picked
    PARKED = "parked"              # a block parked (used, with the reason)
    PUT_BACK = "put_back"          # a block put back (free again)
    GAVE_UP = "gave_up"            # no pair left that this robot can do
    STUCK_HOLDING = "stuck_holding"  # holding a block no cell and no put-back can take
    BLOCK_LOST = "block_lost"      # the gripper reads empty while holding
    FINISHED = "finished"          # nothing left to do (agent, human)
    LEASE_EXPIRED = "lease_expired"  # an agent's claims released after its silence
    BLOCK_STRANDED = "block_stranded"  # a silent robot's held block marked used
    NEIGHBOUR_REPORTED_FROZEN = "neighbour_reported_frozen"
    MARKED_UNREACHABLE = "marked_unreachable"  # cells under a frozen neighbour set aside
    UNMARKED = "unmarked"          # ... and given back
    NEGOTIATION = "negotiation"    # one priority round decided (dvmc.negotiation's log)
    PRIORITY_EXCLUDED = "priority_excluded"  # a bid left out of a round
    HAND_FORGOTTEN = "hand_forgotten"  # a hand not seen for too long dropped from the field
    BACKED_OFF = "backed_off"      # a descent abandoned after a sideways push
    BLOCK_MOVED = "block_moved"    # the block to pick seen elsewhere: the pick re-aimed
    ARM_FAULT = "arm_fault"        # the arm's bridge latched a fault (agent, hardware)
    # --- a robot's driver in the world (dvmc.sim.world, dvmc.runtime.world_process)
    CONTROLLER_SILENT = "controller_silent"  # no joint target for miss_limit cycles
    CONTROLLER_BACK = "controller_back"      # targets again after a silence
    CONTROLLER_JOINED = "controller_joined"  # first targets of a robot that joined late
    # --- the world (what physically happened)
    PLACED = "placed"              # a block released in a cell
    DROPPED = "dropped"            # a block released outside any cell
    GRASP_MISSED = "grasp_missed"  # a grasp with no block in reach
    GRASP_UNKNOWN_BLOCK = "grasp_unknown_block"
    DOUBLE_TAKE = "double_take"    # a block taken while another agent holds it
    CELL_TAKEN_TWICE = "cell_taken_twice"
    FROZEN = "frozen"              # a robot stopped by a fault (its arm holds)
    COLLISION = "collision"        # a contact onset
    SLIPPED = "slipped"            # a held block left the jaws (MuJoCo)
    BLOCK_OFF_TABLE = "block_off_table"  # a block fell off the table (MuJoCo)
    # --- a simulated participant (dvmc.human)
    STANDBY = "standby"            # nothing to take now: waiting at the rest pose
    WITHDRAW = "withdraw"          # the person leaves the cell for good
    WAIT = "wait"                  # waiting for a robot to leave a spot
    PROCEED = "proceed"            # patience ran out: going anyway
    RESUME = "resume"              # the robot left: going on
    BLOCKED = "blocked"            # the path is blocked by a robot
    UNBLOCKED = "unblocked"
    BACK_OFF = "back_off"          # the hand pulled back from a robot
    REST_START = "rest_start"
    REST_END = "rest_end"          # a re-entry
    REACH_START = "reach_start"    # the reaching participant's reach toward the tool
    REACH_END = "reach_end"
    # --- a replayed hand (dvmc.human.replay)
    SHOWN = "shown"
    HIDDEN = "hidden"
    # --- hardware runs (dvmc.runtime.hardware)
    PERCEPTION_EXIT = "perception_exit"  # a perception process exited


class Origin(StrEnum):
    """Who logged an event: the prefix of its ``kind`` column in ``events.csv``."""

    WORLD = "world"    # the world or the hardware supervisor: no prefix
    AGENT = "agent"    # a robot's agent or its driver: ``agent_<kind>``
    HUMAN = "human"    # a participant model: ``human_<kind>``

    @property
    def prefix(self) -> str:
        return "" if self is Origin.WORLD else f"{self.value}_"


_PREFIXED = tuple(o for o in Origin if o is not Origin.WORLD)


@dataclass(frozen=True, slots=True)
class Event:
    """One event: at time ``t`` [s], ``kind`` happened to ``source`` (an agent's
    :class:`~dvmc.ids.AgentId` ``robot/<id>`` / ``human/<id>``, or ``world``,
    ``perception/<id>``), with details ``info``, logged by ``origin``. The fields are in the
    order of the ``events.csv`` columns."""

    t: float
    source: str
    kind: EventKind
    info: Mapping[str, Any] = field(default_factory=dict)
    origin: Origin = Origin.WORLD

    def __post_init__(self) -> None:
        try:
            kind = EventKind(self.kind)
        except ValueError:
            raise EventError(f"kind: unknown event kind {shown(self.kind)}") from None
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "origin", Origin(self.origin))
        if not isinstance(self.t, int | float | np.number) or not math.isfinite(self.t):
            raise EventError(f"t: not a finite time, got {shown(self.t)} ({kind.value})")
        object.__setattr__(self, "t", float(self.t))
        if not isinstance(self.info, Mapping):
            raise EventError(f"info: not a mapping, got {shown(self.info)} ({kind.value})")

    @property
    def label(self) -> str:
        """The ``kind`` column of ``events.csv``: the kind with its origin's prefix."""
        return f"{self.origin.prefix}{self.kind.value}"

    def is_(self, kind: EventKind, origin: Origin = Origin.WORLD) -> bool:
        """``kind`` logged by ``origin`` (the world's by default)."""
        return self.kind is kind and self.origin is origin

    def row(self) -> list[Any]:
        """``[t, source, label, info]``: a row of ``events.csv`` (and of a hardware run's
        ``summary.json`` ``events``), ``info`` still a mapping."""
        return [self.t, self.source, self.label, dict(self.info)]

    def entry(self) -> list[Any]:
        """``[t, kind, info]``: the agent-local form of an agent's report (its source and
        origin are the report's)."""
        return [self.t, self.kind.value, dict(self.info)]

    @classmethod
    def from_entry(cls, entry: Sequence[Any], source: str, origin: Origin) -> Event:
        """The inverse of :meth:`entry`."""
        if not isinstance(entry, Sequence) or isinstance(entry, str) or len(entry) != 3:
            raise EventError(f"entry: not a [t, kind, info] triple, got {shown(entry)}")
        t, kind, info = entry
        return cls(t, source, kind, info, origin)


def parse_label(label: str) -> tuple[EventKind, Origin]:
    """Kind and origin of an ``events.csv`` kind column (``agent_grasped`` → ``GRASPED``,
    ``AGENT``); :class:`EventError` naming ``label`` if it is no kind under any origin."""
    for origin in _PREFIXED:
        if label.startswith(origin.prefix) and label[len(origin.prefix):] in _VALUES:
            return EventKind(label[len(origin.prefix):]), origin
    if label in _VALUES:
        return EventKind(label), Origin.WORLD
    raise EventError(f"kind: unknown event kind {shown(label)} (not one of dvmc.events."
                     f"EventKind, bare or prefixed agent_/human_)")


_VALUES = frozenset(k.value for k in EventKind)


def from_row(t: Any, source: Any, label: Any, info: Any) -> Event:
    """An :class:`Event` from the four values of a row (see :meth:`Event.row`)."""
    if not isinstance(label, str):
        raise EventError(f"kind: not a string, got {shown(label)}")
    kind, origin = parse_label(label)
    try:
        tv = float(t)
    except (TypeError, ValueError):
        raise EventError(f"t: not a time, got {shown(t)} ({label})") from None
    return Event(tv, str(source), kind, info, origin)


def write_events(path: str | Path, events: Iterable[Event]) -> Path:
    """Write ``events.csv``: ``t`` to 0.1 ms, ``details`` as JSON (numpy values as numbers)."""
    p = Path(path)
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_HEADER)
        for e in events:
            w.writerow([f"{e.t:.4f}", e.source, e.label,
                        json.dumps(dict(e.info), default=_json_default)])
    return p


def read_events(path: str | Path) -> list[Event]:
    """Read ``events.csv``. A row that is not an event (a missing column, an unknown kind,
    details that are not a JSON object) raises :class:`EventError` naming the file and row."""
    p = Path(path)
    out: list[Event] = []
    with open(p, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in CSV_HEADER if c not in (reader.fieldnames or ())]
        if missing:
            raise EventError(f"{p}: no column(s) {missing} (expected {list(CSV_HEADER)})")
        for n, row in enumerate(reader, start=2):
            try:
                info = json.loads(row["details"] or "{}")
            except json.JSONDecodeError:
                raise EventError(f"{p} line {n}: details are not JSON: "
                                 f"{shown(row['details'])}") from None
            try:
                out.append(from_row(row["t"], row["source"], row["kind"], info))
            except EventError as exc:
                raise EventError(f"{p} line {n}: {exc}") from None
    return out


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
