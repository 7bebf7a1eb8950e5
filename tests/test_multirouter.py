"""``dvmc launch --routers K``: the agents split over K Zenoh routers (Zenoh's router mode,
standing for K hosts), every process a client of its own router; and the neighbour-list
subscriptions over Zenoh (dvmc.interest). The launched run is four agents on the line layout
(two stations) over two routers, the task completing as in-process.

Every launched run is bounded (``communicate`` with a deadline, ``--timeout``) and its process
group is killed in a ``finally``; ports are free loopback ports picked at run time.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import group_gone

from dvmc.cli import main
from dvmc.runtime.router import robot_groups
from dvmc.sim import World, load_scenario, summary_dict

LAUNCH_TIMEOUT_S = 300.0

#: four robots around the paper's table, one block each into their own side of the grid (a
#: short task: the four blocks placed by ~12 s of simulated time); the run ends 6 s after the
#: last placement (no progress)
SCENARIO = """\
seed = 5
[run]
max_time_s = 30.0
no_progress_timeout_s = 6.0
[[robot]]
id = 1
blocks = [13]
cells = [8]
[[robot]]
id = 2
blocks = [5]
cells = [7]
[[robot]]
id = 3
blocks = [1]
cells = [1]
[[robot]]
id = 4
blocks = [9]
cells = [14]
"""


#: four robots on the line layout (two stations, ``dvmc.task.workcell``), one block each (a
#: short task: every block placed by ~14 s of simulated time in-process, the first at ~8.5 s;
#: the run ends 1 s after the last placement; 15 s without one would end a stalled run).
#: Robots 1-2 (station 0) are router 0's, 3-4 (station 1) router 1's. Robots 2 and 3 stand on
#: the two sides of that boundary and each takes a *transfer* block from the other's station
#: (29: of station 1's −x ring, into station 0's grid; 5: of station 0's +x ring, into station
#: 1's), so they reach into each other's space: their states and their negotiation rounds must
#: cross from router to router. The others place a block of their own ring into their own grid.
SCENARIO_LINE = """\
seed = 3
[run]
max_time_s = 40.0
no_progress_timeout_s = 15.0
[layout]
kind = "line"
""" + "".join(f"[[robot]]\nid = {r}\nblocks = [{b}]\ncells = [{c}]\n" for r, b, c in (
    (1, 1, 5), (2, 29, 7), (3, 5, 20), (4, 25, 26)))
GROUPS = ([1, 2], [3, 4])


def _dvmc(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "dvmc.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True, env=env)


def _kill_group(p: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(timeout=10)


def _pid_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.fixture(scope="module")
def routed(tmp_path_factory):
    """The four-robot line task launched over 2 routers (bounded in wall-clock time, its process
    group killed in any case), and the same scenario in-process."""
    base = tmp_path_factory.mktemp("routers")
    scen = base / "line.toml"
    scen.write_text(SCENARIO_LINE)
    out = base / "launch"
    p = _dvmc("launch", str(scen), "--routers", "2", "--mode", "lockstep", "--out", str(out),
              "--cycle-timeout-ms", "5000", "--timeout", str(LAUNCH_TIMEOUT_S - 30))
    try:
        log, _ = p.communicate(timeout=LAUNCH_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"dvmc launch --routers 2 did not finish within {LAUNCH_TIMEOUT_S} s")
    finally:
        _kill_group(p)
    assert p.returncode == 0, log.decode(errors="replace")
    launched = json.loads((out / "summary.json").read_text())
    ran = summary_dict(World(load_scenario(scen)).run())
    return launched, ran, out


def _negotiation_rounds(out: Path) -> dict[tuple[str, int], tuple[set[int], set[int]]]:
    """The launched run's negotiation rounds from ``events.csv``: (start time, round) ->
    (participants, ids of the agents that logged the round)."""
    rounds: dict[tuple[str, int], tuple[set[int], set[int]]] = {}
    with open(out / "events.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            if row["kind"] != "agent_negotiation":
                continue
            info = json.loads(row["details"])
            parts, seen = rounds.setdefault((f"{info['t']:.4f}", info["round"]), (set(), set()))
            parts.update(info["participants"])
            seen.add(int(row["source"].split("/")[1]))
    return rounds


@pytest.mark.world
def test_four_agents_over_two_routers_complete_the_task_as_in_process(routed):
    launched, ran, out = routed
    rt = launched["runtime"]
    assert rt["zenoh_mode"] == "client" and rt["mode"] == "lockstep"
    assert [(r["router"], r["robots"], r["world"]) for r in rt["routers"]] == [
        (0, [f"robot/{i}" for i in GROUPS[0]], True),
        (1, [f"robot/{i}" for i in GROUPS[1]], False)]
    assert len({r["endpoint"] for r in rt["routers"]}) == 2
    for s in (launched, ran):
        assert s["robots"] == 4 and s["blocks_placed"] == 4, s["deadlock_reason"]
        assert s["collisions"] == 0 and s["double_takes"] == 0
        assert sum(s["contacts"].values()) == 0, s["contacts"]
    # the same blocks in the same cells as in-process
    assert launched["placements"] == ran["placements"]
    assert len(launched["placements"]) == 4
    for rid in (*GROUPS[0], *GROUPS[1]):
        name = f"robot/{rid}"
        a = rt["agents"][name]
        assert a["report"] == "received" and a["exit_reason"] == "stop"
        assert a["received_by_topic"]["state/robot"] > 0
        assert launched["agents"][name]["finished"] is True
        # the same neighbour rule in both transports
        assert (launched["agents"][name]["traffic"]["candidates"]
                == ran["agents"][name]["traffic"]["candidates"])
    # the boundary's robots negotiated with each other across the routers: a round among robots
    # of both groups, logged by agents of both groups (their bids crossed router to router)
    across = [parts for parts, seen in _negotiation_rounds(out).values()
              if parts & set(GROUPS[0]) and parts & set(GROUPS[1])
              and seen & set(GROUPS[0]) and seen & set(GROUPS[1])]
    assert across, "no negotiation round spanned the two routers"


@pytest.mark.world
def test_routers_are_started_and_stopped_by_launch(routed):
    launched, _, out = routed
    procs = launched["runtime"]["processes"]
    assert [p["role"] for p in procs[:2]] == ["router/0", "router/1"]
    for p in procs:
        if p["role"].startswith("router/"):
            assert p["end"] == "stopped by launch (SIGTERM)" and p["returncode"] == 0, p
        else:
            assert p["end"] == "exited" and p["returncode"] == 0, p
        assert _pid_gone(p["pid"]), p  # no orphan
    assert (out / "logs" / "router_0.log").read_text().count("listening on") >= 1


@pytest.mark.world
def test_ctrl_c_stops_routers_and_agents(tmp_path):
    """SIGINT to launch while the run goes on: every process it started is gone (bounded)."""
    scen = tmp_path / "four.toml"
    scen.write_text(SCENARIO)
    out = tmp_path / "out"
    p = _dvmc("launch", str(scen), "--routers", "2", "--out", str(out), "--timeout", "200")
    try:
        deadline = time.monotonic() + 120.0
        # wait (bounded) until the routers and the world are up
        while time.monotonic() < deadline and not (out / "logs" / "world.log").exists():
            assert p.poll() is None, p.communicate()[0].decode(errors="replace")
            time.sleep(0.1)
        assert (out / "logs" / "world.log").exists()
        os.kill(p.pid, signal.SIGINT)
        try:
            p.communicate(timeout=60.0)
        except subprocess.TimeoutExpired:
            pytest.fail("launch did not stop within 60 s of SIGINT")
        assert group_gone(p.pid, 30.0), "a process started by launch outlived it"
    finally:
        _kill_group(p)


def test_robot_groups_are_contiguous_and_balanced():
    assert robot_groups([1, 2, 3, 4, 5, 6, 7, 8], 2) == [[1, 2, 3, 4], [5, 6, 7, 8]]
    assert robot_groups([1, 2, 3, 4, 5], 3) == [[1, 2], [3, 4], [5]]


@pytest.mark.parametrize("argv", [
    ["launch", "--robots", "2", "--routers", "3"],             # more routers than robots
    ["launch", "--robots", "2", "--routers", "-1"],
    ["launch", "--robots", "2", "--routers", "2", "--zenoh-mode", "client",
     "--router", "tcp/127.0.0.1:7447"],
    ["launch", "--robots", "2", "--routers", "2", "--listen", "tcp/127.0.0.1:7447"],
    ["router", "--listen", "tcp/nowhere"],
    ["router", "--listen", "tcp/127.0.0.1:7447", "--connect", "bogus"],
])
def test_bad_router_arguments_exit_2(argv, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "o")] if argv[0] == "launch" else argv) == 2
    err = capsys.readouterr().err
    assert "error" in err
    assert any(flag in err for flag in ("--routers", "--listen", "--connect", "--zenoh-mode"))
    assert not (tmp_path / "o" / "logs").exists()


def test_router_process_exits_cleanly_on_sigterm(tmp_path):
    from dvmc.runtime.common import resolve_listen_endpoint, wait_until_listening

    ep = resolve_listen_endpoint("tcp/127.0.0.1:0")
    p = _dvmc("router", "--listen", ep)
    try:
        assert wait_until_listening([ep], 60.0)
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=30.0)
        assert p.returncode == 0, out
        assert b"listening on" in out
    finally:
        _kill_group(p)


@pytest.mark.world
def test_summary_paths_exist(routed):
    _, _, out = routed
    assert Path(out / "runtime" / "launch.json").exists()
    assert json.loads((out / "runtime" / "launch.json").read_text())["routers"]
