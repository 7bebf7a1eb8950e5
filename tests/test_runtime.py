"""Tests of dvmc.runtime: the world and every agent as separate OS processes over Zenoh.

The process tests start real ``python -m dvmc.cli launch`` runs on loopback (each in its own
process group, with a fresh run id and free ports, so parallel runs never meet). Every wait is a
polling loop or a ``communicate`` with a deadline; every process group started here is killed in
a ``finally``. The unit tests at the end need no process.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
import uuid
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from dvmc.cli import build_parser, main
from dvmc.messages import (
    ArmFault,
    ArmFaultKind,
    Claim,
    ClaimAction,
    ClaimKind,
    ClockTick,
    Hello,
    Join,
    JointState,
    JointTarget,
    Ready,
    ReplayEnd,
    RobotState,
    Roster,
    Status,
    Stop,
)
from dvmc.runtime.args import scenario_argv, scenario_from_args
from dvmc.runtime.common import (
    HELLO,
    PROJECT_TOPIC_ROOTS,
    CycleStats,
    Greeter,
    check_participant,
    resolve_listen_endpoint,
    zenoh_config,
)
from dvmc.runtime.faults import FaultConfig, FaultyTransport
from dvmc.runtime.world_process import LockstepDriver
from dvmc.sim import load_scenario
from dvmc.sim.scenario import PROFILES
from dvmc.sim.world import build_assignment
from dvmc.transport import InProcessBus, encode
from dvmc.transport.zenoh_transport import ZenohTransport

LAUNCH_TIMEOUT_S = 240.0        # the bound of one launched run (wall clock)
CONFLICT = resources.files("dvmc") / "configs" / "conflict.toml"


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------


def _dvmc(*args: str) -> subprocess.Popen:
    """Start ``python -m dvmc.cli ARGS`` in its own process group."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "dvmc.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True, env=env)


def _kill_group(p: subprocess.Popen) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(timeout=10)


def _finish(p: subprocess.Popen, timeout_s: float = LAUNCH_TIMEOUT_S) -> str:
    """Wait (bounded) for ``p``; always kill its whole process group. Returns its output."""
    try:
        out, _ = p.communicate(timeout=timeout_s)
        return out.decode(errors="replace")
    except subprocess.TimeoutExpired:
        pytest.fail(f"dvmc did not finish within {timeout_s} s")
    finally:
        _kill_group(p)


def _launch(out: Path, *args: str, timeout_s: float = LAUNCH_TIMEOUT_S) -> dict:
    p = _dvmc("launch", *args, "--out", str(out), "--timeout", str(timeout_s - 30))
    log = _finish(p, timeout_s)
    assert p.returncode == 0, log
    return json.loads((out / "summary.json").read_text())


def _events(out: Path) -> list[tuple[float, str, str, dict]]:
    import csv

    with open(out / "events.csv") as fh:
        return [(float(r["t"]), r["source"], r["kind"], json.loads(r["details"]))
                for r in csv.DictReader(fh)]


def _check_processes_exited(summary: dict, killed: tuple[str, ...] = ()) -> None:
    for proc in summary["runtime"]["processes"]:
        if proc["role"] in killed:
            assert proc["end"] == "killed by fault injection"
        else:
            assert proc["end"] == "exited", proc
            assert proc["returncode"] == 0, proc


# ------------------------------------------------------------------------------------------
# a whole task: dvmc launch vs dvmc run
# ------------------------------------------------------------------------------------------

#: the paper's blocks on the table's +x and -x sides (blocks 4-7 and 12-15 of
#: ``Layout.paper_default``): eight blocks for the two robots of scenario A, which share every
#: block and cell, claiming them one by one (in-process: 8/8 placed by ~29 s of simulated time,
#: with negotiation rounds on the way; the paper's 16 blocks take ~57 s)
SIDE_BLOCKS = (4, 5, 6, 7, 12, 13, 14, 15)


def _side_blocks_scenario(path: Path) -> Path:
    from dvmc.task.layout import Layout

    blocks = ", ".join("[{:.4f}, {:.4f}, {:.4f}]".format(*Layout.paper_default().blocks[b])
                       for b in SIDE_BLOCKS)
    path.write_text(f'scenario = "A"\nrobots = 2\nseed = 0\n[layout]\nblocks = [{blocks}]\n')
    return path


@pytest.fixture(scope="module")
def full_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("full")
    scen = _side_blocks_scenario(base / "a8.toml")
    launched = _launch(base / "launch", str(scen))
    p = _dvmc("run", str(scen), "--no-figures", "--out", str(base / "run"))
    log = _finish(p, 120.0)
    assert p.returncode == 0, log
    ran = json.loads((base / "run" / "summary.json").read_text())
    return launched, ran, base


@pytest.mark.world
def test_launch_two_robots_completes_like_run(full_runs):
    launched, ran, _ = full_runs
    for s in (launched, ran):
        assert s["robots"] == 2 and s["scenario"] == "A"
        assert not s["deadlocked"], s["deadlock_reason"]
        assert s["blocks_placed"] == s["blocks_total"] == len(SIDE_BLOCKS)
        assert s["collisions"] == 0
        assert s["double_takes"] == 0
        # nothing taken twice: 8 distinct blocks in 8 distinct cells
        assert len(s["placements"]) == len(SIDE_BLOCKS)
        assert len(set(s["placements"].values())) == len(SIDE_BLOCKS)
    # the same outcome, and the same summary keys (plus the runtime section)
    assert set(ran) <= set(launched)
    assert set(launched) - set(ran) == {"runtime"}
    for key in ("blocks_placed", "blocks_total", "deadlocked", "collisions", "double_takes",
                "robots", "scenario", "seed", "preset", "negotiation_enabled"):
        assert launched[key] == ran[key], key


@pytest.mark.world
def test_launch_runtime_section(full_runs):
    launched, _, base = full_runs
    rt = launched["runtime"]
    assert rt["mode"] == "lockstep"
    assert rt["killed"] == [] and rt["joined"] == []
    assert [p["role"] for p in rt["processes"]] == ["world", "robot/1", "robot/2"]
    _check_processes_exited(launched)
    n_cycles = round(launched["sim_time_s"] / 0.002)
    for name in ("robot/1", "robot/2"):
        a = rt["agents"][name]
        assert a["report"] == "received"
        assert a["exit_reason"] == "stop"
        # lockstep: every world cycle's tick was answered by one control step, or skipped
        # (an agent that fell behind answers only the newest tick)
        assert a["cycles"] + a["skipped_ticks"] == pytest.approx(n_cycles, abs=1)
        assert a["skipped_ticks"] < a["cycles"]
        for k in ("overruns", "cycle_ms_p50", "cycle_ms_p99", "cpu_percent"):
            assert k in a
        assert launched["agents"][name]["finished"] is True
    assert rt["world"]["dropped_malformed"] == 0
    assert (base / "launch" / "timeseries.npz").exists()
    assert (base / "launch" / "logs" / "world.log").exists()


# ------------------------------------------------------------------------------------------
# faults
# ------------------------------------------------------------------------------------------


@pytest.mark.world
def test_kill_agent_mid_task(tmp_path):
    """Robot 1 is SIGKILLed at t = 5 s: its arm holds, robot 2 finishes its own share, the run
    ends (no hang) and the summary says what happened."""
    scen = tmp_path / "b.toml"
    # the run ends once robot 2 rests with only robot 1's share left; the timeout is only a
    # safety net (robot 2 may need 5 s per target robot 1's arm blocks before it gives up)
    scen.write_text('scenario = "B"\nrobots = 2\n[run]\nno_progress_timeout_s = 40.0\n')
    out = tmp_path / "out"
    s = _launch(out, str(scen), "--kill-agent", "1", "--kill-at", "5")
    rt = s["runtime"]
    assert [k["robot"] for k in rt["killed"]] == ["robot/1"]
    assert rt["killed"][0]["t"] >= 5.0
    _check_processes_exited(s, killed=("robot/1",))
    # killed: no final report (at most the last flush of its report while it ran)
    assert rt["agents"]["robot/1"]["report"] in ("missing (killed)", "partial (killed)")
    assert rt["agents"]["robot/2"]["exit_reason"] == "stop"
    # the survivor's share done, the dead robot's share left with the reason
    assert not s["deadlocked"], s["deadlock_reason"]
    assert set(s["frozen"]) == {"robot/1"}   # the survivor, however slow, is not dead
    left = set(range(16)) - {int(b) for b in s["placements"]}
    assert left and {int(b) for b in s["unreachable"]["blocks"]} == left
    # every block left names the frozen robot, or has no cell left: every cell left does
    assert all("frozen" in r and "robot/1" in r or r == "no cell left for it"
               for r in s["unreachable"]["blocks"].values())
    assert all("frozen" in r and "robot/1" in r for r in s["unreachable"]["cells"].values())
    assert s["collisions"] == 0 and s["double_takes"] == 0
    events = _events(out)
    # the world noticed and held the arm; the survivor let the lease expire
    assert any(src == "robot/1" and kind == "agent_controller_silent"
               for _, src, kind, _ in events)
    assert any(src == "robot/2" and kind == "agent_lease_expired" and ev["agent"] == "robot/1"
               for _, src, kind, ev in events)
    # the survivor finished its share
    share = build_assignment(load_scenario(scen))["robot/2"]
    placed_by_2 = [ev["block"] for _, src, kind, ev in events
                   if src == "robot/2" and kind == "placed"]
    # (its blocks left over have no cell left: the cells the dead arm blocks, asserted above;
    # how many depends on where the arm stopped: 4 of 8 placed with a goal damper of 89 N s/m,
    # 3 with 177 N s/m, the arm frozen 1.3 cm closer to cell 7)
    stuck = [b for b in share.blocks if s["unreachable"]["blocks"].get(str(b)) ==
             "no cell left for it"]
    assert sorted(placed_by_2 + stuck) == sorted(share.blocks) and len(placed_by_2) >= 3
    assert s["agents"]["robot/2"]["finished"] is True
    assert any(src == "robot/2" and kind == "agent_finished" for _, src, kind, _ in events)


@pytest.mark.world
def test_kill_agent_in_shared_workspace_survivor_finishes(tmp_path):
    """Scenario A (everything shared): robot 2 is SIGKILLed mid-task and its arm stops over
    the table. The survivor does not wait for it: it places every block it can reach, gives up
    what the dead arm blocks, and the run ends because no reachable work is left, not by
    the no-progress timeout."""
    out = tmp_path / "out"
    s = _launch(out, "--robots", "2", "--scenario", "A", "--seed", "0",
                "--kill-agent", "2", "--kill-at", "10")
    _check_processes_exited(s, killed=("robot/2",))
    assert not s["deadlocked"], s["deadlock_reason"]
    assert s["collisions"] == 0 and s["double_takes"] == 0
    assert set(s["frozen"]) == {"robot/2"}   # the survivor, however slow, is not dead
    events = _events(out)
    placed_after = [ev["block"] for t, src, kind, ev in events
                    if src == "robot/1" and kind == "placed" and t > 10.0]
    gave_up = [ev for _, src, kind, ev in events
               if src == "robot/1" and kind in ("agent_gave_up", "agent_marked_unreachable")]
    assert placed_after or gave_up
    left = set(range(16)) - {int(b) for b in s["placements"]}
    assert {int(b) for b in s["unreachable"]["blocks"]} == left
    assert s["agents"]["robot/1"]["finished"] is True


@pytest.mark.world
def test_agent_joining_mid_task_takes_part(tmp_path):
    """Robot 2 of the crossing starts only at t = 2 s: the world does not wait for it at the
    start, and once it joined it gets the claim history and does its share."""
    out = tmp_path / "out"
    s = _launch(out, str(CONFLICT), "--join-agent", "2", "--join-at", "2")
    rt = s["runtime"]
    assert rt["late"] == ["robot/2"] and rt["ready_at_start"] == ["robot/1"]
    assert [j["robot"] for j in rt["joined"]] == ["robot/2"] and not rt["joined"][0]["restart"]
    _check_processes_exited(s)
    assert not s["deadlocked"] and s["blocks_placed"] == 2
    assert s["collisions"] == 0 and s["double_takes"] == 0
    a2 = rt["agents"]["robot/2"]
    assert a2["joined_mid_task"] and a2["claims_replayed"] >= 2   # robot 1's pair
    assert a2["first_t"] >= 2.0
    events = _events(out)
    t_join = min(t for t, src, kind, _ in events
                 if src == "robot/2" and kind == "agent_controller_joined")
    assert t_join >= 2.0
    assert [ev["block"] for _, src, kind, ev in events
            if src == "robot/2" and kind == "placed"] == [1]


@pytest.mark.world
def test_killed_agent_restarted_takes_over_again(tmp_path):
    """Robot 1 is killed before it grasps (t = 0.8 s) and restarted after the lease (t = 3.5 s):
    the restart releases the claims of its previous life, re-claims and finishes."""
    out = tmp_path / "out"
    s = _launch(out, str(CONFLICT), "--kill-agent", "1", "--kill-at", "0.8",
                "--join-agent", "1", "--join-at", "3.5")
    rt = s["runtime"]
    assert [k["robot"] for k in rt["killed"]] == ["robot/1"]
    assert [j["robot"] for j in rt["joined"]] == ["robot/1"] and rt["joined"][0]["restart"]
    roles = [p["role"] for p in rt["processes"]]
    assert roles == ["world", "robot/1", "robot/2", "robot/1-restart"]
    _check_processes_exited(s, killed=("robot/1",))
    assert not s["deadlocked"] and s["blocks_placed"] == 2
    assert s["collisions"] == 0 and s["double_takes"] == 0
    a1 = rt["agents"]["robot/1"]
    assert a1["joined_mid_task"] and a1["claims_released_on_join"] == 2   # block 0 + cell 15
    kinds = [(src, kind) for _, src, kind, _ in _events(out)]
    assert ("robot/1", "agent_controller_silent") in kinds
    assert ("robot/1", "agent_controller_back") in kinds
    assert ("robot/2", "agent_lease_expired") in kinds


@pytest.mark.world
def test_delay_and_loss_crossing_still_completes(tmp_path):
    """The crossing of the paper's conflict experiment with 10 ms delay on every agent-to-agent
    message and 20 % of the state messages lost: no collision, the run completes, every
    negotiation round has one winner for everyone."""
    out = tmp_path / "out"
    s = _launch(out, str(CONFLICT), "--delay-ms", "10", "--loss", "0.2")
    assert not s["deadlocked"] and s["blocks_placed"] == 2
    assert s["collisions"] == 0 and s["double_takes"] == 0
    assert s["runtime"]["faults"] == {"delay_ms": 10.0, "loss": 0.2}
    for name in ("robot/1", "robot/2"):
        a = s["runtime"]["agents"][name]
        assert a["injected_drops"] > 0 and a["injected_delays"] > 0
    winners: dict[int, set] = {}
    for _, _, kind, ev in _events(out):
        if kind == "agent_negotiation":
            winners.setdefault(ev["round"], set()).add(ev["winner"])
    assert winners, "the crossing needs a negotiation"
    assert all(len(w) == 1 for w in winners.values())


def _garbage_payloads(rng: np.random.Generator) -> list[bytes]:
    good = encode(JointTarget(1, 0.5, np.zeros(6)))
    nan = bytearray(good)
    nan[20:28] = struct.pack("<d", math.nan)       # q_d[0]
    inf = bytearray(good)
    inf[12:20] = struct.pack("<d", math.inf)       # t
    wrong_version = bytearray(good)
    wrong_version[2] = 99
    state = encode(RobotState(1, 0.5, 7, np.zeros((12, 3)), np.zeros(3), Status.MOVING))
    return [b"", b"\x00", bytes(rng.integers(0, 256, 64, dtype=np.uint8)), good[:-1],
            good + b"\x00", bytes(nan), bytes(inf), bytes(wrong_version), state[:100],
            b"DV" + bytes(300)]


@pytest.mark.world
def test_garbage_on_every_key_keeps_every_process_running(tmp_path):
    """Malformed, truncated, wrong-version and non-finite payloads (and well-formed messages of
    the wrong type) on every key the project uses: every process keeps running, drops them,
    logs it, and the run reaches its end."""
    run_id = f"tg{uuid.uuid4().hex[:10]}"
    listen = resolve_listen_endpoint("tcp/127.0.0.1:0")
    out = tmp_path / "out"
    # real-time mode: the run lasts 6 s of wall time however fast lockstep would be, so the
    # garbage below arrives while every process is running
    p = _dvmc("launch", "--robots", "2", "--mode", "realtime", "--max-time", "6", "--out",
              str(out), "--run-id", run_id, "--listen", listen, "--timeout",
              str(LAUNCH_TIMEOUT_S - 30))
    rng = np.random.default_rng(7)
    try:
        with ZenohTransport("garbage", zenoh_config(run_id=run_id, connect=[listen])) as g:
            hellos = g.subscribe(HELLO)
            heard: set[str] = set()
            deadline = time.monotonic() + 120.0
            while not {"world", "robot/1", "robot/2"} <= heard:
                assert p.poll() is None, "launch ended before the garbage was sent"
                assert time.monotonic() < deadline, f"no hellos from everyone (heard {heard})"
                for m in hellos.drain():
                    if isinstance(m, Hello):
                        heard.add(m.name)
                time.sleep(0.005)
            # every route to every process exists now (see dvmc.runtime.common)
            topics = []
            for root in PROJECT_TOPIC_ROOTS:
                topics += [root, f"{root}/1", f"{root}/2"]
            topics += [f"{HELLO}/robot/1", f"{HELLO}/world"]
            payloads = _garbage_payloads(rng)
            control = ("clock", "runtime")
            for _ in range(2):
                for topic in topics:
                    for data in payloads:
                        g.publish_raw(topic, data)
                    # a valid message of a type that does not belong on this key
                    wrong = (JointState(1, 0.5, np.zeros(6), np.zeros(6))
                             if topic.startswith(control) else ClockTick(0.5, 3))
                    g.publish(topic, wrong)
                time.sleep(0.05)
        log = _finish(p)
    finally:
        _kill_group(p)
    assert p.returncode == 0, log
    s = json.loads((out / "summary.json").read_text())
    _check_processes_exited(s)
    assert s["sim_time_s"] == pytest.approx(6.0, abs=0.01)
    assert s["collisions"] == 0 and s["double_takes"] == 0
    rt = s["runtime"]
    assert rt["world"]["dropped_malformed"] > 0
    assert rt["world"]["rejected_control"] > 0   # the wrong-type messages on runtime/...
    for name in ("robot/1", "robot/2"):
        a = rt["agents"][name]
        assert a["exit_reason"] == "stop"
        assert a["dropped_malformed"] > 0
        assert a["rejected_messages"] > 0   # the wrong-type messages on clock / arm/state
        log_text = (out / "logs" / f"{name.replace('/', '_')}.log").read_text()
        assert "dropped malformed payload" in log_text


@pytest.mark.world
def test_realtime_mode_reports_cycle_statistics(tmp_path):
    out = tmp_path / "out"
    s = _launch(out, "--robots", "2", "--mode", "realtime", "--max-time", "2")
    rt = s["runtime"]
    assert rt["mode"] == "realtime"
    _check_processes_exited(s)
    assert s["sim_time_s"] == pytest.approx(2.0, abs=0.01)
    assert s["collisions"] == 0
    for name in ("robot/1", "robot/2"):
        a = rt["agents"][name]
        assert a["exit_reason"] == "stop"
        assert a["cycles"] > 0
        assert 0 <= a["overruns"] <= a["cycles"]
        assert a["cycle_ms_p50"] <= a["cycle_ms_p99"] <= a["cycle_ms_max"]
    assert "late_cycles" in rt["world"]


# ------------------------------------------------------------------------------------------
# units (no process)
# ------------------------------------------------------------------------------------------


def test_participant_names():
    for name in ("world", "robot/1", "robot/4", "robot/70", "human/1", "human/2", "launch"):
        assert check_participant(name) == name
        assert Hello(0.0, name).name == name
    for bad in ("robots/1", "robot/", "human/x", "world/1", ""):
        with pytest.raises(ValueError):
            check_participant(bad)


def test_zenoh_config_defaults_stay_on_loopback():
    lock = zenoh_config(run_id="r1")
    assert lock.mode == "peer" and not lock.multicast_scouting
    assert all(e.startswith("tcp/127.0.0.1:") for e in lock.listen)
    assert {"claim", "negotiation", "runtime", "clock", "arm"} <= set(lock.lossless_prefixes)
    rt = zenoh_config(run_id="r1", lockstep=False)
    assert "clock" not in rt.lossless_prefixes and "arm" not in rt.lossless_prefixes
    client = zenoh_config(run_id="r1", mode="client", router="tcp/127.0.0.1:7447")
    assert client.listen == () and client.connect_endpoints == ("tcp/127.0.0.1:7447",)
    ep = resolve_listen_endpoint("tcp/127.0.0.1:0")
    assert ep.startswith("tcp/127.0.0.1:") and not ep.endswith(":0")
    assert resolve_listen_endpoint("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"


def _claim(agent: str, item: int, t: float = 0.0) -> Claim:
    return Claim(agent, t, ClaimKind.BLOCK, item, ClaimAction.CLAIM)


def test_faulty_transport_drops_only_lossy_topics():
    bus = InProcessBus()
    src, dst = bus.endpoint("src"), bus.endpoint("dst")
    states, claims = dst.subscribe("state/robot"), dst.subscribe("claim")
    ft = FaultyTransport(src, FaultConfig(loss=0.5), np.random.default_rng(0))
    st = RobotState(1, 0.0, 0, np.zeros((12, 3)), np.zeros(3))
    for _ in range(200):
        ft.publish("state/robot/1", st)
        ft.publish("claim", _claim("robot/1", 3))
    bus.advance_to(1.0)
    n_states, n_claims = len(states.drain()), len(claims.drain())
    assert n_claims == 200                      # claims are never dropped
    assert 50 < n_states < 150 and ft.dropped == 200 - n_states


def test_faulty_transport_delays_in_order_by_its_clock():
    bus = InProcessBus()
    src, dst = bus.endpoint("src"), bus.endpoint("dst")
    claims, targets = dst.subscribe("claim"), dst.subscribe("arm/target")
    ft = FaultyTransport(src, FaultConfig(delay_s=0.01), np.random.default_rng(0))
    ft.advance(0.0)
    for i in range(3):
        ft.publish("claim", _claim("robot/1", i))
    ft.publish("arm/target/1", JointTarget(1, 0.0, np.zeros(6)))  # not delayed
    bus.advance_to(1.0)
    assert claims.drain() == [] and len(targets.drain()) == 1
    ft.advance(0.009)
    bus.advance_to(2.0)
    assert claims.drain() == []
    ft.advance(0.010)
    bus.advance_to(3.0)
    assert [c.item for c in claims.drain()] == [0, 1, 2]
    assert ft.stats()["held_back_at_end"] == 0


def test_fault_config_validation():
    with pytest.raises(ValueError):
        FaultConfig(loss=1.0)
    with pytest.raises(ValueError):
        FaultConfig(delay_s=-0.001)
    assert not FaultConfig().active and FaultConfig(loss=0.1).active


# every control topic carries one message type; the old overloaded ClockTick forms (and any other
# type) are dropped, and counted where the receiver counts rejections


def _control_bus():
    bus = InProcessBus(encode_roundtrip=True)
    return bus, bus.endpoint("world"), bus.endpoint("robot/1")


def _agent_with_subs(ep):
    from dvmc.runtime.agent_process import AgentProcess
    from dvmc.runtime.common import ARM_FAULT, CLOCK, REPLAY, ROSTER, STOP
    from dvmc.sim.world import build_agent

    ap = AgentProcess(load_scenario(CONFLICT), 1, zenoh_config(run_id="rt"))
    ap.agent = build_agent(ap.scenario, 1, ep)
    ap._stop, ap._clock = ep.subscribe(STOP), ep.subscribe(CLOCK)
    ap._roster, ap._replay = ep.subscribe(ROSTER), ep.subscribe(f"{REPLAY}/1")
    ap._arm_fault = ep.subscribe(f"{ARM_FAULT}/1")
    return ap


def test_greeter_hears_hellos_only():
    bus, world, robot = _control_bus()
    g = Greeter(robot, "robot/1").open()
    world.publish(f"{HELLO}/world", ClockTick(0.0, 0))           # the old hello form
    world.publish(f"{HELLO}/world", Stop(0.0))
    bus.advance_to(0.001)
    assert g.poll() == {} and g.rejected == 2
    Greeter(world, "world").hello(0.5)
    g.hello()                                                     # its own: not "heard"
    bus.advance_to(0.002)
    assert set(g.poll()) == {"world"} and g.rejected == 2
    with pytest.raises(ValueError, match="participant"):
        Greeter(robot, "robot 1")


def test_agent_control_receivers_drop_wrong_types():
    from dvmc.runtime.agent_process import _Exit

    bus, world, robot = _control_bus()
    ap = _agent_with_subs(robot)
    wrong = {"runtime/stop": ClockTick(1.0, 5), "clock": Stop(1.0),
             "runtime/roster": ClockTick(0.0, 0b110), "runtime/replay/1": ClockTick(0.0, 1),
             "arm/fault/1": ClockTick(0.5, 101)}
    for topic, msg in wrong.items():
        world.publish(topic, msg)
    world.publish("arm/fault/1", ArmFault(2, 0.5, ArmFaultKind.PROTECTIVE_STOP))  # not ours
    bus.advance_to(0.001)
    ap._check_exit()                                  # no Stop: no exit
    assert ap._drain_ticks() is None
    assert ap._drain_roster(None) is None
    assert ap._drain_replay() is False
    ap._check_arm_fault(None)
    assert ap.held is None
    assert ap.rejected == len(wrong) + 1
    # the right types do what they are for
    claim = Claim("robot/2", 0.1, ClaimKind.BLOCK, 3)
    world.publish("runtime/replay/1", claim)
    world.publish("runtime/replay/1", ReplayEnd(0.2, 1))
    world.publish("runtime/roster", Roster(0.2, (1, 2, 70)))
    world.publish("clock", ClockTick(0.2, 100))
    world.publish("arm/fault/1", ArmFault(1, 0.3, ArmFaultKind.LINK_LOST))
    bus.advance_to(0.002)
    assert ap._drain_replay() is True and ap.replayed == 1
    assert ap._drain_roster(None) == {"robot/2", "robot/70"}
    assert ap._drain_ticks() == ClockTick(0.2, 100)
    ap._check_arm_fault(None)
    assert ap.held.startswith("arm fault (code 3)")
    e = ap.agent.events[-1]
    assert (e.kind, e.info) == ("arm_fault", {"code": 3})
    world.publish("runtime/stop", Stop(1.0, "end of run"))
    bus.advance_to(0.003)
    with pytest.raises(_Exit, match="stop"):
        ap._check_exit()
    assert ap.rejected == len(wrong) + 1


def test_world_control_receivers_drop_wrong_types():
    from dvmc.runtime.common import JOIN, READY
    from dvmc.runtime.world_process import WorldProcess

    bus, world, robot = _control_bus()
    wp = WorldProcess(load_scenario(CONFLICT), zenoh_config(run_id="rt"))
    wp._join_sub, wp._ready_sub = world.subscribe(JOIN), world.subscribe(READY)
    robot.publish(f"{JOIN}/1", ClockTick(0.0, 1))     # the old join form
    robot.publish(f"{READY}/1", ClockTick(0.0, 1))    # the old ready form
    robot.publish(f"{READY}/1", Join(1))
    bus.advance_to(0.001)
    assert wp._drain_joins() == []
    wp._drain_ready({1, 2})
    assert wp._ready == set() and wp.rejected_control == 3
    robot.publish(f"{JOIN}/1", Join(1))
    robot.publish(f"{JOIN}/9", Join(9))               # not a robot of the scenario
    robot.publish(f"{READY}/1", Ready(1))
    robot.publish(f"{READY}/7", Ready(7))             # not expected
    bus.advance_to(0.002)
    assert wp._drain_joins() == [1]
    wp._drain_ready({1, 2})
    assert wp._ready == {1} and wp.rejected_control == 3


def test_lockstep_driver_liveness_and_rejections():
    bus = InProcessBus()
    world, agent = bus.endpoint("world"), bus.endpoint("agent")
    d = LockstepDriver(1, world, miss_limit=2)
    d.mark_live()
    q = np.full(6, 0.1)
    agent.publish("arm/target/1", JointTarget(2, 0.0, q))          # another robot's
    agent.publish("arm/target/1", JointTarget(1, 5.0, q))          # from the future
    agent.publish("arm/target/1", ClockTick(0.0, 0))               # wrong type
    bus.advance_to(0.001)
    assert not d.poll(0.0) and d.rejected == 3
    agent.publish("arm/target/1", JointTarget(1, 0.0, q))
    bus.advance_to(0.002)
    assert d.poll(0.0)
    d.end_wait(0.0)
    np.testing.assert_array_equal(d.command(0.0, np.zeros(6), np.zeros(6)), q)
    for t in (0.002, 0.004):  # silent: the arm holds the last target, then not waited for
        assert not d.poll(t)
        d.end_wait(t)
        np.testing.assert_array_equal(d.command(t, np.zeros(6), np.zeros(6)), q)
    assert not d.live and d.events[-1].kind == "controller_silent"
    agent.publish("arm/target/1", JointTarget(1, 0.006, 2 * q))
    bus.advance_to(0.01)
    d.end_wait(0.008)
    assert d.live and d.events[-1].kind == "controller_back"
    assert d.info()["cycles_without_target"] == 2


def test_cycle_stats():
    cs = CycleStats(0.002)
    for x in (0.001, 0.0015, 0.003):
        cs.add(x)
    s = cs.summary()
    assert s["cycles"] == 3 and s["overruns"] == 1
    assert s["cycle_ms_p50"] == pytest.approx(1.5)


def _same_scenario(a, b) -> bool:
    import dataclasses

    np.testing.assert_array_equal(a.layout.blocks, b.layout.blocks)
    assert a.layout.grid == b.layout.grid
    return dataclasses.replace(a, layout=None) == dataclasses.replace(b, layout=None)


@pytest.mark.parametrize("argv", [
    ["--robots", "3", "--scenario", "B", "--seed", "4", "--max-time", "12.5"],
    ["--robots", "2", "--no-negotiation", "--preset", "fast"],
])
def test_children_get_the_same_scenario(argv):
    parser = build_parser()
    args = parser.parse_args(["launch", *argv])
    child = parser.parse_args(["agent", "--robot", "1", *scenario_argv(args)])
    assert _same_scenario(scenario_from_args(child), scenario_from_args(args))


def test_children_get_the_same_scenario_file(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('scenario = "B"\nrobots = 2\n[run]\nno_progress_timeout_s = 5.0\n')
    parser = build_parser()
    args = parser.parse_args(["launch", str(f), "--seed", "3", "--max-time", "9"])
    child = parser.parse_args(["world", *scenario_argv(args)])
    sc = scenario_from_args(child)
    assert _same_scenario(sc, scenario_from_args(args))
    assert sc.seed == 3 and sc.run.max_time_s == 9.0 and sc.run.no_progress_timeout_s == 5.0


@pytest.mark.parametrize("argv", [
    ["--robots", "2", "--seed", "7", "--profile", "paper", "--freeze", "1@5"],
    ["--robots", "3", "--scenario", "B", "--profile", "dvmc", "--freeze", "1@5",
     "--freeze", "3@2.5", "--max-time", "20"],
])
def test_run_and_launch_build_the_same_scenario(argv):
    """``dvmc run`` and ``dvmc launch`` (and the launched world and agents) build one scenario
    from the same options, --profile and --freeze included."""
    parser = build_parser()
    run = scenario_from_args(parser.parse_args(["run", *argv]))
    launch_args = parser.parse_args(["launch", *argv])
    launched = scenario_from_args(launch_args)
    assert _same_scenario(run, launched)
    for child_argv in (["world"], ["agent", "--robot", "1"]):
        child = scenario_from_args(parser.parse_args([*child_argv, *scenario_argv(launch_args)]))
        assert _same_scenario(child, launched)
    want = argv[argv.index("--profile") + 1]
    assert launched.profile.name == want and launched.profile == PROFILES[want]
    freezes = [argv[i + 1] for i, a in enumerate(argv) if a == "--freeze"]
    assert [f"{f.robot}@{f.at_s:g}" for f in launched.freezes] == freezes


def test_run_and_launch_build_the_same_scenario_file(tmp_path):
    """A scenario file with its own [[freeze]]: --profile replaces the file's profile and
    --freeze adds to its freezes, for ``dvmc run`` as for ``dvmc launch`` and its children."""
    f = tmp_path / "s.toml"
    f.write_text('scenario = "B"\nrobots = 2\nprofile = "dvmc"\n'
                 '[[freeze]]\nrobot = 2\nat_s = 3.0\n')
    argv = [str(f), "--profile", "paper", "--freeze", "1@5"]
    parser = build_parser()
    run = scenario_from_args(parser.parse_args(["run", *argv]))
    launch_args = parser.parse_args(["launch", *argv])
    launched = scenario_from_args(launch_args)
    child = scenario_from_args(parser.parse_args(["world", *scenario_argv(launch_args)]))
    assert _same_scenario(run, launched) and _same_scenario(child, launched)
    assert launched.profile == PROFILES["paper"]
    assert [(fr.robot, fr.at_s) for fr in launched.freezes] == [(2, 3.0), (1, 5.0)]


@pytest.mark.parametrize("argv", [
    ["launch", "--kill-agent", "1"],                        # no --kill-at
    ["launch", "--kill-agent", "7", "--kill-at", "1"],      # no such robot
    ["launch", "--loss", "1.5"],
    ["agent", "--robot", "9", "--connect", "tcp/127.0.0.1:7447"],
    ["agent", "--robot", "1"],                              # nowhere to connect
])
def test_bad_runtime_arguments_exit_2_without_starting_anything(argv, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "o" / "logs").exists()


@pytest.mark.parametrize("extra", [[], ["--layout", "line"], ["--layout", "grid", "--humans", "1"]])
def test_children_build_the_scenario_the_launcher_built(extra):
    """The agents and the world get the launch's scenario flags (--layout included): each child's
    scenario equals the launcher's."""
    argv = ["launch", "--robots", "6", "--seed", "3", "--max-time", "5", *extra]
    parent = scenario_from_args(build_parser().parse_args(argv))
    child = scenario_from_args(build_parser().parse_args(
        ["world", *scenario_argv(build_parser().parse_args(argv))]))
    assert child.cell_plan.kind == parent.cell_plan.kind
    assert [r.base for r in child.robots] == [r.base for r in parent.robots]
    assert child.seed == parent.seed and child.run.max_time_s == parent.run.max_time_s
    assert len(child.humans) == len(parent.humans)
