"""One arm's bridge: a UR arm (:class:`~dvmc.hardware.driver.URArmDriver`) on one side, the
agents' Zenoh topics on the other — what the simulated world's physical arm is to an agent.

Every cycle (1/dt, 500 Hz, on the wall clock):

1. read the measured joints and publish ``JointState(id, t, q, dq)`` on ``arm/state/<id>``
   (``t`` = wall clock − the run's epoch, the time base every process of the run shares);
2. take the newest ``JointTarget`` of this robot from ``arm/target/<id>`` (others are refused
   and counted) and stream it through the driver's safety filter with one ``servoJ``;
3. after a latched fault (protective stop, lost link, watchdog, ...) publish
   ``ClockTick(t, 100·id + code)`` on ``arm/fault/<id>`` (codes :data:`FAULT_CODES`) every
   :data:`FAULT_EVERY` cycles and stop commanding: the arm holds; its agent holds too
   (:mod:`dvmc.runtime.agent_process`) and the other robots see a robot that no longer moves.

The process (``dvmc bridge``, started by ``dvmc launch --hardware``) prints one JSON line
``{"event": "connected", "q": [...]}`` on stdout once the arm is connected (its parent
supervises the connection with a deadline and kills a bridge that hangs in ``ur_rtde``), runs
until ``runtime/stop``, SIGTERM/SIGINT or its parent's end, then closes the driver
(``servoStop``, ``stopScript``) and writes ``<out>/runtime/arm_<id>.json``: the driver's
report, the loop's period p50/p99 and compute time, refused targets and the fault.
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

import numpy as np

from dvmc.hardware.driver import HardwareError, ServoConfig, URArmDriver, raise_priority
from dvmc.messages import ClockTick, JointState, JointTarget
from dvmc.proc import SignalLatch
from dvmc.transport.zenoh_transport import ZenohConfig, ZenohTransport

log = logging.getLogger(__name__)

FAULT_TOPIC = "arm/fault"
STOP_TOPIC = "runtime/stop"
FAULT_EVERY = 25
#: ``ClockTick.step`` of a fault notice
FAULT_CODES = {"protective stop": 1, "emergency stop": 2, "link lost": 3,
               "the control script stopped": 4, "targets refused": 5,
               "the controller refused servoJ": 6}


def fault_code(fault: str) -> int:
    for prefix, code in FAULT_CODES.items():
        if fault.startswith(prefix) or prefix in fault:
            return code
    return 9


def fault_name(code: int) -> str:
    return next((k for k, v in FAULT_CODES.items() if v == code), "fault")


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
                 max_cycles: int | None = None) -> None:
        self.id = robot_id
        self.driver = URArmDriver(host, servo, name=f"arm {robot_id} (UR at {host})")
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
            drv.command(None if newest is None else newest.q_d)
            if drv.fault is not None and k % FAULT_EVERY == 0:
                tr.publish(fault_topic, ClockTick(max(t, 0.0),
                                                  100 * self.id + fault_code(drv.fault)))
            st.compute.append(time.monotonic() - now)
            k += 1
            if k % 50 == 0:
                if self._latch.name is not None:
                    self.exit_reason = f"signal {self._latch.name}"
                    return
                if any(isinstance(m, ClockTick) for m in stop.drain()):
                    self.exit_reason = "stop"
                    return
                if self.exit_with_parent and os.getppid() != self.ppid:
                    self.exit_reason = "the launching process is gone"
                    return
            if self.max_cycles is not None and k >= self.max_cycles:
                self.exit_reason = f"{k} cycles done"
                return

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
