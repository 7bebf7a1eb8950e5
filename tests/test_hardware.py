"""The hardware path without a robot: the safety filter, the configuration, the connection
guard, and the unmodified ``ur_rtde`` against the project's fake UR controller (each fake its own
process on its own loopback address, since ``ur_rtde`` holds the interpreter while it waits).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from dvmc.errors import ConfigError
from dvmc.hardware import rtde_protocol as rp
from dvmc.hardware.config import hardware_from_dict
from dvmc.hardware.driver import HardwareError, SafetyFilter, ServoConfig, URArmDriver
from tests.helpers import assert_config_error, with_sigint_ignored

pytest.importorskip("rtde_control")

Q0 = np.array([0.0, -1.9, 1.9, -1.571, -1.571, 0.0])
CONFLICT = Path(__file__).resolve().parents[1] / "src/dvmc/configs/conflict.toml"
# the UR ports are fixed, so every fake needs its own address; derived from the pid so that
# concurrent runs of this file (other worktrees, other workers) never share one
_PID = os.getpid()
_NET = f"127.{100 + _PID % 150}.{(_PID // 150) % 250}"


def addr(i: int) -> str:
    return f"{_NET}.{i}"
#: lenient timing for a loaded, shared 2-core test machine, where a process can wait 0.7 s for a
#: core (seen during the full suite); a lab uses the defaults (10 Hz, 0.2 s)
LENIENT = {"watchdog_hz": 0.2, "stale_limit_s": 8.0, "connect_timeout_s": 5.0}


# ------------------------------------------------------------------ helpers
def _wait(cond, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


class Fake:
    def __init__(self, host: str, log: Path, q0=Q0, extra=()) -> None:
        self.host, self.log = host, log
        args = ["--q0=" + ",".join(map(repr, map(float, q0)))] if q0 is not None else list(extra)
        self.fh = open(log, "wb")  # noqa: SIM115
        self.p = subprocess.Popen([sys.executable, "-m", "dvmc.cli", "fake-ur", "--host", host,
                                   *args], stdout=self.fh, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL)

        def up():
            try:
                rp.probe(host, 0.5)
                return True
            except rp.ProbeError:
                assert self.p.poll() is None, self.text()
                return False

        _wait(up, 60.0, f"the fake UR on {host}")
        # ours, not another process's on the same address (it prints this once bound)
        _wait(lambda: f"fake UR controller on {host}" in self.text(), 120.0, "its banner")
        assert self.p.poll() is None, self.text()

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def has(self, what: str) -> bool:
        return what in self.text()

    def signal(self, sig) -> None:
        self.p.send_signal(sig)

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.fh.close()


@pytest.fixture
def fake(tmp_path, request):
    fakes = []

    def make(host: str, q0=Q0, extra=()):
        f = Fake(host, tmp_path / f"fake-{host}.log", q0, extra)
        fakes.append(f)
        return f

    yield make
    for f in fakes:
        f.stop()


def dashboard(host: str, cmd: str) -> str:
    with socket.create_connection((host, rp.DASHBOARD_PORT), timeout=2) as s:
        f = s.makefile("rb")
        f.readline()
        s.sendall(cmd.encode() + b"\n")
        return f.readline().decode().strip()


class SilentPeer:
    """Accepts connections on the UR ports of ``host`` and never answers."""

    def __init__(self, host: str, ports=(rp.DASHBOARD_PORT, rp.RTDE_PORT)) -> None:
        self.socks, self.conns = [], []
        for port in ports:
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
            s.listen(4)
            self.socks.append(s)
            threading.Thread(target=self._accept, args=(s,), daemon=True).start()

    def _accept(self, s) -> None:
        while True:
            try:
                c, _ = s.accept()
            except OSError:
                return
            self.conns.append(c)

    def close(self) -> None:
        for s in self.socks + self.conns:
            s.close()


# ------------------------------------------------------------------ safety filter (pure)
def test_first_command_is_the_measured_configuration():
    q = Q0 + 0.01
    f = SafetyFilter(ServoConfig(), q)
    assert f.offer(q + 0.05)
    np.testing.assert_array_equal(f.next_command(), q)  # not the target
    assert not np.array_equal(f.next_command(), q)      # then it moves toward the target


def test_commands_respect_speed_acceleration_and_position_limits():
    cfg = ServoConfig(max_speed_rad_s=1.0, max_accel_rad_s2=5.0, max_jump_rad=10.0,
                      q_min=(-1.0,) * 6, q_max=(1.0,) * 6)
    f = SafetyFilter(cfg, np.zeros(6))
    target = np.array([0.8, -0.5, 3.0, 0.0, 0.2, -3.0])   # joints 3 and 6 beyond the limits
    f.offer(target)
    cmds = np.array([f.next_command() for _ in range(2000)])   # 4 s
    v = np.diff(cmds, axis=0) / cfg.dt
    a = np.diff(v, axis=0) / cfg.dt
    assert np.abs(v).max() <= 1.0 + 1e-9
    assert np.abs(a).max() <= 5.0 + 1e-6
    assert cmds.min() >= -1.0 and cmds.max() <= 1.0
    # it gets there (clamped to the position limits), without overshoot
    np.testing.assert_allclose(cmds[-1], np.clip(target, -1, 1), atol=1e-9)
    assert np.all(cmds[:, 0] <= 0.8 + 1e-9) and np.all(cmds[:, 1] >= -0.5 - 1e-9)
    # a 0.8 rad move at 1 rad/s, 5 rad/s² takes 0.8/1 + 1/5 = 1.0 s (trapezoid): not sooner
    t_reach = np.argmax(np.abs(cmds[:, 0] - 0.8) < 1e-6) * cfg.dt
    assert 0.99 <= t_reach <= 1.1
    assert f.clamped > 0


def test_nan_wrong_shape_and_jumps_are_refused_and_the_arm_keeps_its_course():
    cfg = ServoConfig(max_jump_rad=0.1)
    f = SafetyFilter(cfg, Q0)
    good = Q0 + 0.05
    assert f.offer(good)
    bad = [Q0 + np.array([np.nan, 0, 0, 0, 0, 0]), Q0 + np.inf, Q0[:5], "x",
           good + np.array([0, 0, 0.2, 0, 0, 0])]     # a 0.2 rad jump
    for b in bad:
        assert not f.offer(b)
    assert f.refused == len(bad) and f.refused_in_row == len(bad)
    assert "jump of 0.200 rad" in f.last_refusal
    np.testing.assert_array_equal(f.target, good)      # still heading for the last good one
    assert f.offer(good + 0.05)
    assert f.refused_in_row == 0
    # the first target is checked against the measured configuration
    f2 = SafetyFilter(cfg, Q0)
    assert not f2.offer(Q0 + 0.5)


def test_the_jump_allowance_grows_with_the_gap_between_stamped_targets():
    """limit = max_jump_rad + max_stream_speed_rad_s · Δt: after a 60 ms gap (a descheduled
    bridge) the agent's target 0.2 rad further on is taken; 2 ms later it is a jump."""
    cfg = ServoConfig(max_jump_rad=0.1, max_stream_speed_rad_s=3.0)
    f = SafetyFilter(cfg, Q0)
    assert f.offer(Q0 + 0.05, t=1.000)
    assert not f.offer(Q0 + 0.25, t=1.002)               # 0.2 rad in 2 ms: limit 0.106
    assert "limit 0.106 rad" in f.last_refusal
    assert f.offer(Q0 + 0.25, t=1.060)                   # the same 60 ms later: limit 0.28
    assert not f.offer(Q0 + 0.25 + 0.29, t=1.120)        # 0.29 > 0.1 + 3.0 · 0.06 = 0.28
    assert f.offer(Q0 + 0.25 + 0.27, t=1.120)
    # without stamps the fixed limit applies; a non-finite stamp counts as none
    assert not f.offer(Q0 + 0.52 + 0.15)
    assert not f.offer(Q0 + 0.52 + 0.15, t=float("nan"))
    # the arm itself still moves within its speed limit toward the accepted target
    for _ in range(5):
        q = f.next_command()
    assert np.all(np.abs(np.diff([f.next_command() for _ in range(3)], axis=0))
                  <= cfg.max_speed_rad_s * cfg.dt + 1e-12)
    del q


def test_servo_config_and_hardware_file_validation():
    for kw, field, value in ((dict(lookahead_time_s=0.5), "lookahead_time_s", "0.5"),
                             (dict(gain=50), "gain", "50"),
                             (dict(max_speed_rad_s=4.0), "max_speed_rad_s", "4.0"),
                             (dict(q_min=(1.0,) * 6, q_max=(0.0,) * 6), "q_min", "1.0"),
                             (dict(watchdog_hz=float("nan")), "watchdog_hz", "nan")):
        with pytest.raises(ConfigError) as e:
            ServoConfig(**kw)
        assert_config_error(e, field, value)
    ok = {"arm": [{"robot": 1, "host": "127.0.0.2"}, {"robot": 2, "host": "ur2.lab"}],
          "servo": {"gain": 400}}
    hw = hardware_from_dict(ok)
    assert hw.arm(2).host == "ur2.lab" and hw.arm(1).servo.gain == 400
    assert hw.arm(1).gripper is None
    # [gripper] defaults for every arm; an arm overrides them or has none (gripper = false)
    hw = hardware_from_dict({**ok, "gripper": {"pin": 1, "object_input": 3},
                             "arm": [{"robot": 1, "host": "a", "gripper": {"pin": 0}},
                                     {"robot": 2, "host": "b", "gripper": False},
                                     {"robot": 3, "host": "c"}]})
    g1, g3 = hw.arm(1).gripper, hw.arm(3).gripper
    assert (g1.pin, g1.object_input, g1.output) == (0, 3, "tool") and hw.arm(2).gripper is None
    assert (g3.pin, g3.object_input) == (1, 3)
    for bad, field in (
        ({"arm": [{"robot": 1, "hots": "127.0.0.2"}]}, "arm[1].hots"),
        ({"arm": [{"robot": 1}]}, "arm[1].host"),
        ({"arm": [{"robot": 1, "host": "1.2.3"}]}, "arm[1].host"),
        ({"arm": [{"robot": 1, "host": "a"}, {"robot": 1, "host": "b"}]}, "arm[2].robot"),
        ({"arm": [{"robot": 1, "host": "a"}, {"robot": 2, "host": "a"}]}, "arm[2].host"),
        ({"arm": [{"robot": 1, "host": "a", "servo": {"gain": 1e5}}]}, "arm[1].servo.gain"),
        ({"arm": []}, "arm"),
        ({"arm": [{"robot": 1, "host": "a"}], "cameras": 1}, "cameras"),
        ({"arm": [{"robot": 1, "host": "a"}], "gripper": {"output": "flange"}},
         "gripper.output"),
        ({"arm": [{"robot": 1, "host": "a"}], "gripper": {"pin": 2}}, "gripper.pin"),
        ({"arm": [{"robot": 1, "host": "a", "gripper": {"pin": 7, "output": "standard",
                                                        "object_input": 8}}]},
         "arm[1].gripper.object_input"),
        ({"arm": [{"robot": 1, "host": "a", "gripper": {"pni": 1}}]}, "arm[1].gripper.pni"),
        ({"arm": [{"robot": 1, "host": "a", "gripper": 1}]}, "arm[1].gripper"),
    ):
        with pytest.raises(ConfigError) as e:
            hardware_from_dict(bad)
        assert str(e.value).startswith(field), (str(e.value), field)


# ------------------------------------------------------------------ connection guard
@pytest.mark.world
def test_wrong_address_and_silent_peer_fail_clearly_within_the_timeout():
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match=re.escape(addr(9)) + r":29999: .*nothing listening"):
        URArmDriver(addr(9), ServoConfig(connect_timeout_s=1.0)).connect()
    peer = SilentPeer(addr(8))
    try:
        with pytest.raises(HardwareError, match=re.escape(addr(8)) + r":29999: accepted the "
                                                r"connection but did not answer within 1 s"):
            URArmDriver(addr(8), ServoConfig(connect_timeout_s=1.0)).connect()
        # the dashboard greets but RTDE stays silent: named too
        peer.close()
        peer = SilentPeer(addr(7), ports=(rp.RTDE_PORT,))
        greeter = socket.socket()
        greeter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        greeter.bind((addr(7), rp.DASHBOARD_PORT))
        greeter.listen(2)

        def greet():
            c, _ = greeter.accept()
            c.sendall(b"Connected: Universal Robots Dashboard Server\n")
            peer.conns.append(c)

        threading.Thread(target=greet, daemon=True).start()
        with pytest.raises(HardwareError, match=re.escape(addr(7)) + r":30004: accepted"):
            URArmDriver(addr(7), ServoConfig(connect_timeout_s=1.0)).connect()
        peer.socks.append(greeter)
    finally:
        peer.close()
    assert time.monotonic() - t0 < 30  # bounded (each attempt by its 1 s timeout)


def test_bridge_command_on_a_wrong_address_exits_2_with_one_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "dvmc.cli", "bridge", "--robot", "1", "--host",
                        addr(9), "--servo-json", json.dumps({"connect_timeout_s": 1.0}),
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr + p.stdout
    assert f"{addr(9)}:29999" in p.stdout
    rep = json.loads((tmp_path / "runtime" / "arm_1.json").read_text())
    assert "nothing listening" in rep["exit_reason"]


# ------------------------------------------------------------------ ur_rtde against the fake
@pytest.mark.world
def test_ur_rtde_streams_to_the_fake_with_watchdog_and_stops_on_close(fake):
    f = fake(addr(2))
    d = URArmDriver(addr(2), ServoConfig(**LENIENT))
    first = d.connect()
    np.testing.assert_allclose(first.q, Q0, atol=1e-12)
    _wait(lambda: f.has("watchdog armed at 0.2 Hz"), 10, "the watchdog")
    target = Q0 + np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    sent = []
    next_t = time.monotonic()
    for _ in range(750):   # 1.5 s at 500 Hz
        r = d.read()
        sent.append(d.command(target))
        next_t += 0.002
        time.sleep(max(0.0, next_t - time.monotonic()))
    assert d.fault is None, d.fault
    np.testing.assert_array_equal(sent[0], first.q)     # first command = measured
    np.testing.assert_allclose(sent[-1], target, atol=1e-9)
    # the fake's joints followed the servo targets (first-order lag, 25 ms); the loop keeps
    # streaming the target meanwhile, as a control loop does (a silent PC would let the 0.2 Hz
    # watchdog stop the script on a loaded machine before the check)

    def settled():
        x = d.read()
        d.command(target)
        return x if abs(x.q[0] - target[0]) < 1e-3 else None

    r = _wait(settled, 20, "the arm to reach the target")
    assert r.q[0] > Q0[0] + 0.049
    assert d.report()["targets_refused"] == 0
    d.close()
    _wait(lambda: f.has("script ended: stop script command"), 10, "the script to end")
    assert f.has("servo stop")
    assert f.text().index("servo stop") < f.text().index("script ended: stop script command")


@pytest.mark.world
def test_protective_stop_is_latched_reported_and_never_unlocked(fake):
    f = fake(addr(3))
    d = URArmDriver(addr(3), ServoConfig(**LENIENT))
    d.connect()
    for _ in range(50):
        d.read()
        assert d.command(Q0) is not None
    f.signal(signal.SIGUSR1)   # the fake's protective stop
    _wait(lambda: (d.read(), d.fault)[1], 10, "the fault")
    assert d.fault == "protective stop"
    assert d.command(Q0 + 0.01) is None          # latched: nothing is sent any more
    n = d.report()["cycles"]
    for _ in range(20):
        d.read()
        d.command(Q0)
    assert d.report()["cycles"] == n and d.fault == "protective stop"
    d.close()
    assert dashboard(addr(3), "safetystatus") == "Safetystatus: PROTECTIVE_STOP"
    assert not f.has("unlocked")


@pytest.mark.world
def test_watchdog_expiry_stops_the_program_and_is_latched(fake):
    f = fake(addr(4))
    d = URArmDriver(addr(4), ServoConfig(**{**LENIENT, "watchdog_hz": 5.0}))
    d.connect()
    for _ in range(20):
        d.read()
        d.command(Q0)
    time.sleep(1.0)   # a hung PC: no kick for 1 s > 1/5 Hz (creates the fault, not a sync)
    _wait(lambda: f.has("script ended: watchdog expired"), 10, "the watchdog to expire")
    _wait(lambda: (d.read(), d.fault)[1], 10, "the fault")
    assert d.fault.startswith("the control script stopped")
    assert d.command(Q0) is None
    d.close()


@pytest.mark.world
def test_lost_link_is_latched_and_close_does_not_hang(fake):
    f = fake(addr(5))
    d = URArmDriver(addr(5), ServoConfig(**LENIENT))
    d.connect()
    for _ in range(20):
        d.read()
        d.command(Q0)
    f.p.kill()     # the controller is gone: every connection closed
    f.p.wait()
    _wait(lambda: (d.read(), d.fault)[1], 15, "the fault")
    assert d.fault.startswith("link lost")
    assert d.command(Q0) is None
    d.close()      # nothing sent on a lost link; returns


@pytest.mark.world
def test_silent_peer_mid_run_ends_the_bridge_with_link_lost(fake, tmp_path):
    f = fake(addr(6))
    servo = json.dumps({**LENIENT, "stale_limit_s": 1.0})
    p = subprocess.Popen([sys.executable, "-m", "dvmc.cli", "bridge", "--robot", "1", "--host",
                          addr(6), "--servo-json", servo, "--max-cycles", "2000",
                          "--out", str(tmp_path)], stdout=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    assert json.loads(line)["event"] == "connected"
    f.signal(signal.SIGUSR2)   # the controller hangs: connections open, nothing answered
    assert p.wait(120) == 0    # ends by itself, does not hang in ur_rtde
    rep = json.loads((tmp_path / "runtime" / "arm_1.json").read_text())
    # ours (no new state for stale_limit_s) or ur_rtde's own read deadline, whichever first
    assert rep["fault"].startswith("link lost ("), rep["fault"]
    assert rep["loop"]["cycles"] == 2000


# ------------------------------------------------------------------ the whole set-up
def _hw_file(tmp_path: Path, hosts, gripper: str = "") -> Path:
    p = tmp_path / "hardware.toml"
    lines = ["[servo]"] + [f"{k} = {v}" for k, v in LENIENT.items()]
    if gripper:
        lines += ["[gripper]", gripper]
    for i, h in enumerate(hosts, start=1):
        lines += ["[[arm]]", f"robot = {i}", f'host = "{h}"']
    p.write_text("\n".join(lines) + "\n")
    return p


def _start_q(robot: int) -> list[float]:
    from dvmc.sim.scenario import load_scenario
    from dvmc.sim.world import initial_configuration

    return initial_configuration(load_scenario(CONFLICT), robot)[1].tolist()


def _conflict_without_cap(tmp_path: Path) -> Path:
    """The conflict scenario with its time caps at 600 s: the arms run in wall-clock time, so a
    starved machine stretches the run (150 s, the file's cap, was reached at load 9)."""
    text = CONFLICT.read_text()
    for key in ("max_time_s", "no_progress_timeout_s"):
        assert f"{key} = 150.0" in text
        text = text.replace(f"{key} = 150.0", f"{key} = 600.0")
    p = tmp_path / "conflict.toml"
    p.write_text(text)
    return p


@pytest.mark.world
def test_two_robot_task_completes_on_two_fake_controllers(fake, tmp_path):
    from dvmc.hardware.config import load_hardware
    from dvmc.runtime.hardware import launch_hardware
    from dvmc.sim.scenario import load_scenario

    hosts = (addr(12), addr(13))
    for i, h in enumerate(hosts, start=1):   # each with a gripper on tool output 0 (DI 2)
        fake(h, q0=None, extra=["--q0=" + ",".join(map(repr, _start_q(i))),
                                "--gripper", "tool:0:2"])
    scen = _conflict_without_cap(tmp_path)
    sc = load_scenario(scen)
    hw = load_hardware(_hw_file(tmp_path, hosts, 'output = "tool"\npin = 0\nobject_input = 2'))
    s = launch_hardware(sc, [str(scen)], hw, tmp_path / "out", timeout_s=900, echo=False)
    assert s["stop_reason"] == "every block placed", s["stop_reason"]
    assert s["blocks_placed"] == 2 and not s["deadlocked"] and s["faults"] == []
    assert s["placements"] == {"0": "robot/1", "1": "robot/2"}
    # done before the scenario's cap; the arms run in wall-clock time, so no tighter bound holds
    # on a loaded machine
    assert 0 < s["completion_time_s"] < sc.run.max_time_s
    for rid in (1, 2):
        arm = s["arms"][f"robot/{rid}"]
        assert arm["fault"] is None and arm["targets_refused"] == 0
        assert arm["loop"]["targets_received"] > 1000
        assert arm["exit_reason"] == "stop"
        agent = s["agents"][f"robot/{rid}"]
        assert agent["finished"] and agent["held"] is None
        # the gripper was opened at the start, closed once (at the grasp) and opened once (at
        # the release); the object-detected readings told the agent it held its block
        assert arm["gripper"]["commands"] == 3 and arm["gripper"]["closed"] is False
        kinds = [kind for _t, kind, _info in agent["events"]]
        assert "grasped" in kinds and "block_lost" not in kinds, kinds
    # both controllers were stopped cleanly: servoStop, then the script ended
    for f in (tmp_path / f"fake-{h}.log" for h in hosts):
        log = f.read_text()
        assert "script ended: stop script command" in log
        close, opened = log.find("digital out tool 0 = 1"), log.find("digital out tool 0 = 0")
        assert 0 < close < opened and log.count("digital out tool 0") == 2, log[-2000:]


@pytest.mark.world
def test_protective_stop_mid_run_holds_that_robot_and_the_other_finishes(fake, tmp_path):
    hosts = (addr(22), addr(23))
    fakes = [fake(h, q0=_start_q(i)) for i, h in enumerate(hosts, start=1)]
    p = subprocess.Popen([sys.executable, "-m", "dvmc.cli", "launch", "--hardware",
                          str(_hw_file(tmp_path, hosts)), str(_conflict_without_cap(tmp_path)),
                          "--out", str(tmp_path / "out"), "--timeout", "900"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in p.stdout:
        lines.append(line)
        if "the run starts" in line:
            fakes[0].signal(signal.SIGUSR1)   # arm 1: protective stop
    assert p.wait(900) == 0, "".join(lines)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["faults"] and s["faults"][0]["robot"] == 1
    assert s["faults"][0]["fault"] == "protective stop"
    assert s["stop_reason"] == "every robot without a fault finished"
    assert s["placements"] == {"1": "robot/2"}
    assert s["agents"]["robot/1"]["held"].startswith("arm fault (code 1)")
    assert s["arms"]["robot/1"]["fault"] == "protective stop"
    assert s["arms"]["robot/2"]["fault"] is None
    assert any("arm 1: protective stop" in ln for ln in lines)
    assert dashboard(hosts[0], "safetystatus") == "Safetystatus: PROTECTIVE_STOP"



@pytest.mark.world
def test_a_block_that_slips_from_the_gripper_is_lost_not_placed(fake, tmp_path):
    """Robot 1's gripper reads empty (object-detected input drops, SIGHUP to its fake) while
    it carries its block: its agent notices, the block is not counted as placed, and robot 2
    still places its own."""
    hosts = (addr(32), addr(33))
    fakes = [fake(h, q0=None, extra=["--q0=" + ",".join(map(repr, _start_q(i))),
                                     "--gripper", "tool:0:2"])
             for i, h in enumerate(hosts, start=1)]
    hw = _hw_file(tmp_path, hosts, 'output = "tool"\npin = 0\nobject_input = 2')
    p = subprocess.Popen([sys.executable, "-m", "dvmc.cli", "launch", "--hardware", str(hw),
                          str(_conflict_without_cap(tmp_path)), "--out", str(tmp_path / "out"),
                          "--timeout", "900"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # when robot 1's jaws close on its block, the block slips (the input stays low until the
    # jaws open again, so the agent reads "closed and empty" once it holds the block)
    _wait(lambda: fakes[0].has("digital out tool 0 = 1"), 600, "robot 1's grasp")
    fakes[0].p.send_signal(signal.SIGHUP)
    out = p.communicate(timeout=900)[0]
    assert p.returncode == 0, out[-3000:]
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["placements"] == {"1": "robot/2"}, (s["placements"], out[-2000:])
    assert [(b["block"], b["robot"]) for b in s["lost_blocks"]] == [(0, "robot/1")]
    assert s["deadlocked"] and "lost (gripper empty): block 0 by robot/1" in s["stop_reason"]
    assert any(e[1] == "block_lost" for e in s["agents"]["robot/1"]["events"])
    assert fakes[0].has("gripper: the object slipped")


@pytest.mark.world
def test_camera_tables_start_perception_whose_hands_reach_the_agents(fake, tmp_path):
    """A [[camera]] table (a video of the real hand photos, the camera 2 m to the side of the
    cell so the hand is seen but far from every arm): the launch starts `dvmc perceive`, both
    agents receive the hand (human 2: the photos show a left hand), the run ends by the task's
    end (every block placed, or every robot finished) and the perception process is stopped
    with it (by SIGINT, also when the
    launch was started with SIGINT ignored, as a script's or a CI step's background job is).
    Whether both blocks are placed is not asserted here: on a starved machine (this test beside
    another world test on two cores) a robot of this wall-clock run can give its block up
    (`test_two_robot_task_completes_on_two_fake_controllers` asserts the task)."""
    from dvmc.perception.geometry import CameraModel
    from dvmc.runtime.processes import perception_python

    photos = Path(__file__).resolve().parents[1] / ".cache" / "opencv-doc"
    video = tmp_path / "hands.avi"
    subprocess.run([perception_python(), "-m", "dvmc.perception", "make-video",
                    str(photos / "handSrc.jpg"), str(photos / "handDst.jpg"), "--out", str(video),
                    "--fps", "10", "--repeat", "5"], check=True, capture_output=True, timeout=120)
    K = np.array([[900.0, 0, 320], [0, 900.0, 240], [0, 0, 1]])
    R = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])       # looking down
    (tmp_path / "camera.json").write_text(json.dumps(CameraModel(
        K, np.zeros(5), (640, 480), R, np.array([2.0, 2.0, 1.0])).to_dict()))
    hosts = (addr(42), addr(43))
    for i, h in enumerate(hosts, start=1):
        fake(h, q0=_start_q(i))
    hw = _hw_file(tmp_path, hosts)
    hw.write_text(hw.read_text() + '[[camera]]\nhuman = 1\nvideo = "hands.avi"\n'
                  'camera_file = "camera.json"\nloop = true\n')
    p = subprocess.run(with_sigint_ignored([
        sys.executable, "-m", "dvmc.cli", "launch", "--hardware", str(hw),
        str(_conflict_without_cap(tmp_path)), "--out", str(tmp_path / "out"), "--timeout",
        "900"]), capture_output=True, text=True, timeout=1000)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["stop_reason"].startswith(("every block placed", "every robot finished")), \
        s["stop_reason"]
    assert s["blocks_placed"] >= 1
    for rid in (1, 2):
        seen = s["agents"][f"robot/{rid}"]["hand_observations"]
        assert set(seen) == {"2"} and seen["2"] > 5, seen
    perc = [r for r in s["processes"] if r["role"] == "perception/1"]
    assert len(perc) == 1 and perc[0]["returncode"] == 0, perc   # ended by the launch's SIGINT
    assert not any(e[2] == "perception_exit" for e in s["events"])


def test_camera_table_validation(tmp_path):
    (tmp_path / "v.avi").write_bytes(b"x")
    arm = [{"robot": 1, "host": "a"}]
    hw = hardware_from_dict({"arm": arm, "camera": [{"human": 3, "video": "v.avi",
                                                     "loop": True}]}, tmp_path)
    c = hw.cameras[0]
    assert c.video == str((tmp_path / "v.avi").resolve())
    assert c.perceive_args() == ["--human", "3", "--video", c.video, "--loop"]
    for cams, field in (
        ([{"video": "v.avi"}], "camera[1].human"),
        ([{"human": 1}], "camera[1].camera"),
        ([{"human": 1, "camera": 0, "video": "v.avi"}], "camera[1].camera"),
        ([{"human": 1, "video": "missing.avi"}], "camera[1].video"),
        ([{"human": 1, "camera": 0, "camera_file": "nope.json"}], "camera[1].camera_file"),
        ([{"human": 1, "camera": 0}, {"human": 2, "camera": 1}], "camera[2].human"),
        ([{"human": 1, "camera": 0, "loop": True}], "camera[1].loop"),
        ([{"human": 1, "video": "v.avi", "depth": True}], "camera[1].depth"),
        ([{"human": 1, "camera": -1}], "camera[1].camera"),
        ([{"human": 1, "camera": 0, "fps": 30}], "camera[1].fps"),
        ({"human": 1}, "camera"),
    ):
        with pytest.raises(ConfigError) as e:
            hardware_from_dict({"arm": arm, "camera": cams}, tmp_path)
        assert str(e.value).startswith(field), (str(e.value), field)


def test_run_end_follows_placements_rest_and_faults():
    """The hardware run's end (dvmc.runtime.hardware.RunEnd): every block placed and the robots
    at rest (1 s later), every live robot resting with blocks left (with or without a fault),
    no progress, the time cap; "" while work goes on."""
    from dvmc.messages import Status
    from dvmc.runtime.hardware import END_AFTER_S, REST_WAIT_S, RunEnd

    R, W = Status.RESTING, Status.MOVING
    e = RunEnd((0, 1), 10.0, 60.0, 150.0)
    assert e.reason(11.0, {0}, {1: R, 2: W}, [1, 2], False) == ""
    assert e.reason(12.0, {0, 1}, {1: R, 2: R}, [1, 2], False) == ""    # placed: 1 s to go
    assert e.reason(12.0 + END_AFTER_S, {0, 1}, {1: R, 2: R}, [1, 2], False) == \
        "every block placed"
    e = RunEnd((0, 1), 10.0, 60.0, 150.0)
    assert e.reason(20.0, {0, 1}, {1: R, 2: W}, [1, 2], False) == ""
    assert e.reason(20.5 + REST_WAIT_S, {0, 1}, {1: R, 2: W}, [1, 2], False) == ""
    assert e.reason(21.0 + REST_WAIT_S + END_AFTER_S, {0, 1}, {1: R, 2: W}, [1, 2],
                    False).startswith("every block placed (robots [2] not at rest")
    # a robot gave its block up and every robot finished: nothing is left to happen
    e = RunEnd((0, 1), 10.0, 60.0, 150.0)
    assert e.reason(30.0, {1}, {1: R, 2: R}, [1, 2], False) == \
        "every robot finished with 1/2 blocks placed"
    assert RunEnd((0, 1), 10.0, 60.0, 150.0).reason(30.0, {1}, {2: R}, [2], True) == \
        "every robot without a fault finished"
    assert RunEnd((0, 1), 10.0, 60.0, 150.0).reason(30.0, {1}, {}, [], True) == \
        "every arm has a fault"
    e = RunEnd((0, 1), 10.0, 60.0, 150.0)
    e.last_progress = 50.0
    assert e.reason(109.0, {1}, {1: W, 2: R}, [1, 2], False) == ""
    assert e.reason(110.5, {1}, {1: W, 2: R}, [1, 2], False) == "no block placed for 60 s"
    e = RunEnd((0, 1), 10.0, 600.0, 150.0)
    assert e.reason(160.5, {1}, {1: W}, [1], False) == "max_time_s 150 s reached"
