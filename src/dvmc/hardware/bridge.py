"""One arm's bridge: a UR arm (:class:`~dvmc.hardware.driver.URArmDriver`) on one side, the
agents' Zenoh topics on the other — what the simulated world's physical arm is to an agent.

Every cycle (1/dt, 500 Hz, on the wall clock):

1. read the measured joints and publish ``JointState(id, t, q, dq)`` on ``arm/state/<id>``
   (``t`` = wall clock − the run's epoch, the time base every process of the run shares);
2. take the newest ``JointTarget`` of this robot from ``arm/target/<id>`` (others are refused
   and counted) and stream it through the driver's safety filter with one ``servoJ``;
3. after a latched fault (protective stop, lost link, watchdog, ...) publish
   ``ArmFault(id, t, kind)`` on ``arm/fault/<id>`` (kind :class:`~dvmc.messages.ArmFaultKind`
   from the driver's fault text, :func:`fault_kind`) every :data:`FAULT_EVERY` cycles and stop
   commanding: the arm holds; its agent holds too (:mod:`dvmc.runtime.agent_process`) and the
   other robots see a robot that no longer moves.

The process (``dvmc bridge``, started by ``dvmc launch --hardware``) prints one JSON line
``{"event": "connected", "q": [...]}`` on stdout once the arm is connected (its parent
supervises the connection with a deadline and kills a bridge that hangs in ``ur_rtde``), runs
until :class:`~dvmc.messages.Stop` on ``runtime/stop``, SIGTERM/SIGINT or its parent's end,
then closes the driver (``servoStop``, ``stopScript``) and writes ``<out>/runtime/arm_<id>.json``:
the driver's report, the loop's period p50/p99 and compute time, refused targets and the fault.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dvmc.hardware.driver import HardwareError, ServoConfig, URArmDriver, raise_priority
from dvmc.hardware.gripper import READING_EVERY, GripperConfig, reading_width, should_close
from dvmc.messages import (
    ArmFault,
    ArmFaultKind,
    GripperState,
    JointState,
    JointTarget,
    RobotState,
    Stop,
)
from dvmc.proc import SignalLatch
from dvmc.transport.zenoh_transport import ZenohConfig, ZenohTransport

log = logging.getLogger(__name__)

FAULT_TOPIC = ArmFault.TOPIC
STOP_TOPIC = Stop.TOPIC
FAULT_EVERY = 25


def fault_kind(fault: str) -> ArmFaultKind:
    """The kind of the driver's fault text ``fault`` (the first kind whose text it contains;
    :attr:`ArmFaultKind.OTHER` if none)."""
    for kind in ArmFaultKind:
        if kind is not ArmFaultKind.OTHER and (fault.startswith(kind) or kind in fault):
            return kind
    return ArmFaultKind.OTHER


def percentiles_ms(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    ms = np.asarray(values) * 1e3
    p50, p99 = np.percentile(ms, [50, 99])
    return {"p50": round(float(p50), 4), "p99": round(float(p99), 4),
            "max": round(float(ms.max()), 4)}


@dataclass
class BridgeStats:
    periods: list[float]
    compute: list[float]
    targets: int = 0
    rejected: int = 0
    late: int = 0


class ArmBridge:
    """The bridge of robot ``robot_id`` (see the module docstring)."""

    def __init__(self, robot_id: int, host: str, zcfg: ZenohConfig, *,
                 servo: ServoConfig | None = None, epoch: float | None = None,
                 out_dir: str | Path = "results/hardware", exit_with_parent: bool = False,
                 max_cycles: int | None = None, gripper: GripperConfig | None = None) -> None:
        self.id = robot_id
        self.driver = URArmDriver(host, servo, name=f"arm {robot_id} (UR at {host})",
                                  gripper=gripper)
        self.zcfg = zcfg
        self.epoch = time.time() if epoch is None else epoch
        self.out = Path(out_dir)
        self.exit_with_parent = exit_with_parent
        self.ppid = os.getppid()
        self.max_cycles = max_cycles
        self.stats = BridgeStats([], [])
        self._latch = SignalLatch()
        self.exit_reason = ""
        self.transport: ZenohTransport | None = None

    def _now(self) -> float:
        return time.time() - self.epoch

    def run(self) -> int:
        code = 0
        raise_priority()
        with self._latch:
            try:
                first = self.driver.connect()
                print(json.dumps({"event": "connected", "robot": self.id,
                                  "q": first.q.tolist()}), flush=True)
                self.transport = ZenohTransport(f"arm/{self.id}", self.zcfg)
                self._loop()
            except HardwareError as exc:
                self.exit_reason = str(exc)
                print(json.dumps({"event": "error", "robot": self.id, "error": str(exc)}),
                      flush=True)
                code = 2
            except Exception as exc:  # a bug or a transport failure: still stop the arm
                log.exception("arm %d: bridge crashed", self.id)
                self.exit_reason = f"crashed: {type(exc).__name__}: {exc}"
                code = 1
            finally:
                self.driver.close()
        self._report()
        if self.transport is not None:
            with contextlib.suppress(Exception):
                self.transport.close()
        if self.driver.fault is not None and self.driver.fault.startswith("link lost"):
            # ur_rtde's threads may be stuck on a silent peer: do not wait for them
            sys.stdout.flush()
            os._exit(code)
        return code

    def _loop(self) -> None:
        tr = self.transport
        assert tr is not None
        targets = tr.subscribe(f"{JointTarget.TOPIC}/{self.id}", queue_maxlen=8)
        stop = tr.subscribe(STOP_TOPIC)
        state_topic = f"{JointState.TOPIC}/{self.id}"
        fault_topic = f"{FAULT_TOPIC}/{self.id}"
        gripper = self.driver.gripper
        status = None if gripper is None else tr.subscribe(f"{RobotState.TOPIC}/{self.id}",
                                                           queue_maxlen=8)
        grip_topic = f"{GripperState.TOPIC}/{self.id}"
        drv, st, dt = self.driver, self.stats, self.driver.cfg.dt
        next_t = time.monotonic()
        prev_start: float | None = None
        k = 0
        while True:
            now = time.monotonic()
            if now < next_t:
                time.sleep(next_t - now)
                now = time.monotonic()
            if now - next_t > dt:
                st.late += 1
                next_t = now
            next_t += dt
            if prev_start is not None:
                st.periods.append(now - prev_start)
            prev_start = now
            r = drv.read()
            t = self._now()
            tr.publish(state_topic, JointState(self.id, t, r.q, r.dq))
            newest = None
            for m in targets.drain():
                if isinstance(m, JointTarget) and m.robot_id == self.id:
                    if newest is None or m.t > newest.t:
                        newest = m
                else:
                    st.rejected += 1
            if newest is not None:
                st.targets += 1
            if newest is None:
                drv.command(None)
            else:
                drv.command(newest.q_d, newest.t)
            if status is not None:
                self._gripper(tr, status, grip_topic, t, k)
            if drv.fault is not None and k % FAULT_EVERY == 0:
                tr.publish(fault_topic, ArmFault(self.id, max(t, 0.0), fault_kind(drv.fault)))
            st.compute.append(time.monotonic() - now)
            k += 1
            if k % 50 == 0:
                if self._latch.name is not None:
                    self.exit_reason = f"signal {self._latch.name}"
                    return
                if any(isinstance(m, Stop) for m in stop.drain()):
                    self.exit_reason = "stop"
                    return
                if self.exit_with_parent and os.getppid() != self.ppid:
                    self.exit_reason = "the launching process is gone"
                    return
            if self.max_cycles is not None and k >= self.max_cycles:
                self.exit_reason = f"{k} cycles done"
                return

    def _gripper(self, tr: ZenohTransport, status: Any, topic: str, t: float, k: int) -> None:
        """Close/open the jaws on the agent's newest status; publish the reading (see
        :mod:`dvmc.hardware.gripper`)."""
        drv = self.driver
        newest = None
        for m in status.drain():
            if isinstance(m, RobotState) and m.robot_id == self.id and (
                    newest is None or m.t >= newest.t):
                newest = m
        if newest is not None:
            drv.set_gripper(should_close(newest.status))
        if k % READING_EVERY == 0 and drv.gripper_closed is not None:
            seen = drv.object_detected()
            if seen is not None:
                closed = drv.gripper_closed
                tr.publish(topic, GripperState(self.id, max(t, 0.0),
                                               reading_width(drv.gripper, closed, seen), 0.0,
                                               closed))

    def _report(self) -> None:
        st = self.stats
        data = {"robot_id": self.id, "pid": os.getpid(), "exit_reason": self.exit_reason,
                **self.driver.report(),
                "loop": {"cycles": len(st.compute), "period_ms": percentiles_ms(st.periods),
                         "compute_ms": percentiles_ms(st.compute), "late_cycles": st.late,
                         "targets_received": st.targets, "rejected_messages": st.rejected}}
        path = self.out / "runtime" / f"arm_{self.id}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(data, indent=2) + "\n")
        os.replace(tmp, path)
