"""Agent identities (dvmc.ids): one type for robot/<n> and human/<n>, compatible with the string."""

from __future__ import annotations

import json
import pickle

import pytest

from dvmc.errors import ConfigError
from dvmc.ids import HUMAN_CODE_OFFSET, AgentId, AgentKind
from dvmc.messages import PARTICIPANT_NAME, Claim, ClaimKind
from dvmc.transport.codec import decode, encode


def test_agent_ids_know_their_kind_and_number() -> None:
    r, h = AgentId.robot(3), AgentId.human(12)
    assert (r, r.kind, r.num, r.is_robot) == ("robot/3", AgentKind.ROBOT, 3, True)
    assert (h, h.kind, h.num, h.is_robot) == ("human/12", AgentKind.HUMAN, 12, False)
    assert AgentId("robot/3") is not r and AgentId(r) is r
    assert AgentId.parse("world") is None and AgentId.parse("perception/1") is None
    assert AgentId.parse("human/0") == "human/0"
    for bad in ("robot/03", "robot/-1", "robot/", "Robot/1", "robot/1/tool", 3, None):
        with pytest.raises(ConfigError, match="agent_id must be robot/<n> or human/<n>"):
            AgentId(bad)


def test_the_holder_code_round_trips_and_keeps_robots_and_humans_apart() -> None:
    for a in (AgentId.robot(0), AgentId.robot(64), AgentId.human(0), AgentId.human(7)):
        assert AgentId.from_code(a.code) == a
    assert AgentId.robot(5).code == 5 and AgentId.human(2).code == -HUMAN_CODE_OFFSET - 2
    with pytest.raises(ConfigError, match="is no agent's"):
        AgentId.from_code(-1)   # -1: nobody holds the block


def test_an_agent_id_is_the_string_everywhere_a_string_went() -> None:
    ids = [AgentId.robot(10), AgentId.robot(2), AgentId.human(1)]
    plain = ["robot/10", "robot/2", "human/1"]
    assert sorted(ids) == sorted(plain)   # claims break ties in string order: robot/10 < robot/2
    assert {a: 1 for a in ids} == {p: 1 for p in plain}
    assert json.dumps(ids) == json.dumps(plain) and f"{ids[0]}" == "robot/10"
    back = pickle.loads(pickle.dumps(ids))   # Dask ships scenarios and results between processes
    assert back == ids and all(type(a) is AgentId for a in back)
    m = decode(encode(Claim(ids[0], 1.0, ClaimKind.BLOCK, 3)))
    assert m.agent_id == ids[0]
    # the runtime's participant names are the agent ids, the world and the launcher
    assert all(PARTICIPANT_NAME.fullmatch(a) for a in ids + ["world", "launch"])
    assert not PARTICIPANT_NAME.fullmatch("robot/03")
