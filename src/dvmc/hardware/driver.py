"""A UR arm driven over RTDE with ``ur_rtde`` (``pip install 'dvmc[ur]'``): the same interface
as the simulated arm — measured joint state in, joint target ``q_d`` out — with the safety
rules in the driver.

Streaming: one ``servoJ(q, v, a, t, lookahead_time, gain)`` per cycle at 1/``dt`` (500 Hz,
``t = dt = 0.002 s``, lookahead 0.1 s, gain 300 by default: :class:`ServoConfig`), the RTDE
watchdog kicked in the same cycle; joints are read through ``RTDEReceiveInterface``.

Safety (each rule tested in ``tests/test_hardware.py``):

* the first command equals the measured configuration (:class:`SafetyFilter` starts there);
* every command is clamped to the joint position limits, the joint speed limit and the joint
  acceleration limit (conservative defaults, :class:`ServoConfig`). The approach to a target is
  braking-aware: per joint ``v_des = sign(e) · min(|e|/dt, (√(δ² + 8·a_max·|e|) − δ)/2)``,
  ``δ = a_max·dt`` (the speed from which steps decelerating by ``δ`` stop exactly at the
  target: the discrete form of ``√(2·a_max·|e|)``) with the error
  ``e = clip(q_target, q_min, q_max) − q_cmd``, then ``|v − v_prev| ≤ a_max·dt`` and
  ``|v| ≤ v_max``, and
  ``q_cmd ← clip(q_cmd + v·dt, q_min, q_max)``;
* a target with a NaN/infinite entry, of the wrong shape, or farther than
  ``max_jump_rad + max_stream_speed_rad_s · (t − t_accepted)`` from the previous accepted
  target (the first one: from the measured configuration; ``t`` the targets' own time stamps)
  is refused: the arm goes on toward the last accepted target; ``refuse_limit`` refusals in a
  row latch a fault. The allowance grows with the time between the two targets because a
  bridge that was descheduled for a few tens of milliseconds (a busy PC) finds the agent's
  target legitimately further on (a 60 ms gap at 2.2 rad/s is 0.13 rad); a fixed limit would
  refuse that target and every later one, each further from the stale accepted target, until
  the fault latched. A target moving faster than the UR's own joint maximum (3.14 rad/s) is
  refused whatever the gap;
* the RTDE watchdog (``setWatchdog(watchdog_hz)``: the controller stops the program when no
  input package arrives for ``1/watchdog_hz``) is armed at connection and kicked every cycle;
* a protective stop, an emergency stop, the control script no longer running (the watchdog
  expired, or the program was stopped on the pendant), a lost link (a connection closed, or no
  new state for ``stale_limit_s``) or a controller refusing ``servoJ`` is **latched**: the
  driver stops commanding (the arm holds), reports it (:attr:`URArmDriver.fault`) and never
  unlocks anything by software (no dashboard ``unlock protective stop``, no script re-upload);
  a person clears the fault on the pendant and the run is started again;
* :meth:`URArmDriver.close` (also on Ctrl-C / SIGTERM through the caller's ``finally``) sends
  ``servoStop`` and ``stopScript`` while the link is up, then disconnects.

Connection guard: ``ur_rtde`` holds the interpreter (it keeps the GIL) while it waits for a
controller's answer, without a timeout. :meth:`URArmDriver.connect` therefore first probes the
address in Python with a timeout (:func:`~dvmc.hardware.rtde_protocol.probe`: dashboard
greeting, RTDE protocol and controller version), so that a wrong address or a silent peer is a
clear :class:`HardwareError` within ``connect_timeout_s``. A peer that answers the probe and
then hangs can still block ``ur_rtde``: the bridge process (:mod:`dvmc.hardware.bridge`) is
therefore supervised by its parent, which kills it when it does not report "connected" in time.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dvmc.errors import ConfigError, DvmcError, check_positive
from dvmc.hardware.gripper import GripperConfig
from dvmc.hardware.rtde_protocol import ProbeError, probe

log = logging.getLogger(__name__)

NQ = 6
#: what the driver reads from the receive interface
RECEIVE_VARIABLES = ["timestamp", "actual_q", "actual_qd", "target_q", "runtime_state",
                     "robot_mode", "safety_mode", "safety_status_bits", "robot_status_bits",
                     "actual_digital_input_bits", "actual_digital_output_bits"]
# ur_rtde's own argument bounds (rtde_control_interface.h)
LOOKAHEAD_RANGE = (0.03, 0.2)
GAIN_RANGE = (100.0, 2000.0)
#: servoJ's speed and acceleration arguments (ur_rtde requires them; the servo law ignores them)
SERVOJ_SPEED, SERVOJ_ACCEL = 0.5, 0.5
CAUSE_WAIT_S = 0.1
"""How long [s] a fault that a protective or emergency stop would also cause (the control
script stopped, servoJ refused) waits for the safety bits before it is latched under its own
name: ``ur_rtde``'s receive and control interfaces read two RTDE streams, and a protective stop
pauses the program, so the pause (or a refused servoJ) can be seen a few packages before the
safety bits that explain it. The fault is latched either way; only its name waits."""


class HardwareError(DvmcError):
    """The robot could not be reached or refused to run (the message says which and why)."""


@dataclass(frozen=True)
class ServoConfig:
    """Streaming and safety parameters of one UR arm (SI units; defaults in parentheses).

    dt (0.002 s):
        the cycle and servoJ's ``t``: 500 Hz, the e-Series controller rate.
    lookahead_time_s (0.1 s), gain (300):
        servoJ's smoothing look-ahead (0.03-0.2 s) and proportional gain (100-2000).
    q_min, q_max (±6.2 rad):
        joint position limits of the commands (the UR5's are ±2π; 0.08 rad margin).
    max_speed_rad_s (1.5 rad/s), max_accel_rad_s2 (10 rad/s²):
        per-joint limits of the commands: about half and a quarter of the UR5's 3.14 rad/s and
        40 rad/s². The controller's task motions (medium preset) reach 2.2 rad/s and 25 rad/s²
        at their peaks (sampled at 50 Hz in the conflict scenario): there the arm is slowed and
        lags its virtual robot (``commands_clamped`` counts those cycles).
    max_jump_rad (0.1 rad), max_stream_speed_rad_s (3.14 rad/s):
        a target farther than ``max_jump_rad + max_stream_speed_rad_s · Δt`` (any joint) from
        the previous accepted one, ``Δt`` the time between their stamps, is refused.
    refuse_limit (50):
        this many refused targets in a row latch a fault (0.1 s at 500 Hz).
    watchdog_hz (10 Hz):
        RTDE watchdog: the controller stops the program after ``1/watchdog_hz`` (0.1 s) without
        an input package (a hung or dead PC; without new servoJ commands the arm would hold
        its last target anyway, the watchdog also ends the program).
    stale_limit_s (0.2 s):
        no new controller state for this long is a lost link.
    connect_timeout_s (3 s):
        bound of the connection guard (probe).
    stop_decel_rad_s2 (2.0 rad/s²):
        ``servoStop`` deceleration.
    """

    dt: float = 0.002
    lookahead_time_s: float = 0.1
    gain: float = 300.0
    q_min: tuple[float, ...] = (-6.2,) * NQ
    q_max: tuple[float, ...] = (6.2,) * NQ
    max_speed_rad_s: float = 1.5
    max_accel_rad_s2: float = 10.0
    max_jump_rad: float = 0.1
    max_stream_speed_rad_s: float = 3.14
    refuse_limit: int = 50
    watchdog_hz: float = 10.0
    stale_limit_s: float = 0.2
    connect_timeout_s: float = 3.0
    stop_decel_rad_s2: float = 2.0

    def __post_init__(self) -> None:
        for name in ("dt", "max_speed_rad_s", "max_accel_rad_s2", "max_jump_rad",
                     "max_stream_speed_rad_s",
                     "watchdog_hz", "stale_limit_s", "connect_timeout_s", "stop_decel_rad_s2"):
            check_positive(name, getattr(self, name))
        lo, hi = LOOKAHEAD_RANGE
        if not lo <= self.lookahead_time_s <= hi:
            raise ConfigError("lookahead_time_s", self.lookahead_time_s,
                              f"must be within [{lo}, {hi}] s (servoJ)")
        lo, hi = GAIN_RANGE
        if not lo <= self.gain <= hi:
            raise ConfigError("gain", self.gain, f"must be within [{lo:g}, {hi:g}] (servoJ)")
        if self.max_speed_rad_s > 3.14:
            raise ConfigError("max_speed_rad_s", self.max_speed_rad_s,
                              "must be <= 3.14 rad/s (the UR joint maximum)")
        if self.max_accel_rad_s2 > 40.0:
            raise ConfigError("max_accel_rad_s2", self.max_accel_rad_s2,
                              "must be <= 40 rad/s² (the UR joint maximum)")
        if not isinstance(self.refuse_limit, int) or self.refuse_limit < 1:
            raise ConfigError("refuse_limit", self.refuse_limit, "must be an integer >= 1")
        for name in ("q_min", "q_max"):
            v = getattr(self, name)
            a = np.asarray(v, dtype=float) if isinstance(v, Sequence) else None
            if a is None or a.shape != (NQ,) or not np.all(np.isfinite(a)):
                raise ConfigError(name, v, "must be 6 finite joint angles [rad]")
            object.__setattr__(self, name, tuple(float(x) for x in a))
        if any(lo >= hi for lo, hi in zip(self.q_min, self.q_max, strict=True)):
            raise ConfigError("q_min", self.q_min, f"must be below q_max {self.q_max}")

    @classmethod
    def from_mapping(cls, d: dict[str, Any], where: str = "arm") -> ServoConfig:
        """From a TOML table (unknown keys refused, naming the key)."""
        known = {f for f in cls.__dataclass_fields__}
        for k in d:
            if k not in known:
                raise ConfigError(f"{where}.{k}", d[k],
                                  f"is not a servo parameter (known: {', '.join(sorted(known))})")
        try:
            return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})
        except ConfigError as exc:
            raise ConfigError(f"{where}.{exc.field}", exc.value, exc.reason) from None


@dataclass
class SafetyFilter:
    """Turns the controller's targets into servo commands that respect the limits (see the
    module docstring for the law). Starts at the measured configuration ``q_measured``; the
    first command it returns is that configuration."""

    cfg: ServoConfig
    q_measured: np.ndarray
    q_cmd: np.ndarray = field(init=False)
    v: np.ndarray = field(init=False)
    target: np.ndarray = field(init=False)
    refused: int = 0
    refused_in_row: int = 0
    clamped: int = 0
    last_refusal: str = ""
    _first: bool = True
    _t_accepted: float | None = None

    def __post_init__(self) -> None:
        q = np.asarray(self.q_measured, dtype=float)
        if q.shape != (NQ,) or not np.all(np.isfinite(q)):
            raise HardwareError(f"measured joints {q.tolist()} are not 6 finite angles")
        self.q_cmd = q.copy()
        self.target = q.copy()
        self.v = np.zeros(NQ)
        self._lo = np.asarray(self.cfg.q_min)
        self._hi = np.asarray(self.cfg.q_max)

    def _check(self, q_d: Any, t: float | None) -> np.ndarray | None:
        try:
            a = np.asarray(q_d, dtype=float)
        except (TypeError, ValueError):
            self.last_refusal = "not numeric"
            return None
        if a.shape != (NQ,):
            self.last_refusal = f"shape {a.shape}, not (6,)"
            return None
        if not np.all(np.isfinite(a)):
            self.last_refusal = f"non-finite entry {a.tolist()}"
            return None
        jump = float(np.max(np.abs(a - self.target)))
        limit = self.cfg.max_jump_rad
        if t is not None and self._t_accepted is not None:
            limit += self.cfg.max_stream_speed_rad_s * max(0.0, t - self._t_accepted)
        if jump > limit:
            self.last_refusal = (f"jump of {jump:.3f} rad from the previous target (limit "
                                 f"{limit:.3g} rad)")
            return None
        return a

    def offer(self, q_d: Any, t: float | None = None) -> bool:
        """Offer a new target stamped ``t`` [s] (None: no stamp, the fixed ``max_jump_rad``
        applies); False (and counted) when it is refused."""
        if t is not None and not math.isfinite(t):
            t = None
        a = self._check(q_d, t)
        if a is None:
            self.refused += 1
            self.refused_in_row += 1
            return False
        self.refused_in_row = 0
        self.target = a
        if t is not None:
            self._t_accepted = t
        return True

    def next_command(self) -> np.ndarray:
        """The next servo command (the measured configuration the first time)."""
        if self._first:
            self._first = False
            return self.q_cmd.copy()
        cfg, dt = self.cfg, self.cfg.dt
        # aim at the target clipped to the position limits: the arm brakes before a limit
        e = np.clip(self.target, self._lo, self._hi) - self.q_cmd
        dv = cfg.max_accel_rad_s2 * dt
        ae = np.abs(e)
        v_des = np.sign(e) * np.minimum(ae / dt, 0.5 * (np.sqrt(dv * dv + 8.0 * cfg.max_accel_rad_s2
                                                                * ae) - dv))
        v = np.clip(np.clip(v_des, self.v - dv, self.v + dv), -cfg.max_speed_rad_s,
                    cfg.max_speed_rad_s)
        q = np.clip(self.q_cmd + v * dt, self._lo, self._hi)
        if not np.allclose(q, self.target, atol=1e-12) and not np.array_equal(v, v_des):
            self.clamped += 1
        self.v = (q - self.q_cmd) / dt
        self.q_cmd = q
        return q.copy()


@dataclass(frozen=True)
class JointReading:
    t: float            # controller time stamp [s]
    q: np.ndarray       # (6,) measured joints [rad]
    dq: np.ndarray      # (6,) measured joint speeds [rad/s]


def raise_priority(niceness: int = -10) -> bool:
    """Ask the OS to favour this process (``nice -10``; needs CAP_SYS_NICE, e.g. root): a
    500 Hz loop on a busy machine otherwise oversleeps by tens of ms. False when refused."""
    import os

    try:
        os.nice(niceness)
        return True
    except OSError:
        return False


def _import_ur_rtde() -> tuple[Any, Any, Any]:
    try:
        import rtde_control
        import rtde_io
        import rtde_receive
    except ImportError:
        raise HardwareError("the UR driver needs ur_rtde: pip install 'dvmc[ur]'") from None
    return rtde_control, rtde_receive, rtde_io


class URArmDriver:
    """One UR arm over RTDE (see the module docstring).

    ``connect()``; then every cycle ``read()`` and ``command(q_d)``; ``close()`` at the end.
    After a latched fault :attr:`fault` names it, ``command`` sends nothing and ``read``
    returns the last measured state.
    """

    def __init__(self, host: str, cfg: ServoConfig | None = None, *, name: str = "",
                 gripper: GripperConfig | None = None) -> None:
        self.host = host
        self.cfg = cfg or ServoConfig()
        self.gripper = gripper
        self.gripper_closed: bool | None = None   # the last command sent (None: none yet)
        self.gripper_commands = 0
        self.name = name or f"UR at {host}"
        self.fault: str | None = None
        self.fault_wall: float | None = None
        self.filter: SafetyFilter | None = None
        self.controller_version: tuple[int, ...] = ()
        self.cycles = 0
        self.servoj_refused = 0
        self._rc: Any = None
        self._rr: Any = None
        self._io: Any = None
        self._last: JointReading | None = None
        self._last_stamp = -math.inf
        self._last_new_wall = 0.0
        self._link_ok = False
        self._closed = False

    # ------------------------------------------------------------------ connection
    def connect(self) -> JointReading:
        """Probe (bounded), connect both interfaces, arm the watchdog; returns the first state."""
        rtde_control, rtde_receive, rtde_io = _import_ur_rtde()
        try:
            self.controller_version = probe(self.host, self.cfg.connect_timeout_s)
        except ProbeError as exc:
            raise HardwareError(f"{self.name}: {exc}") from None
        freq = 1.0 / self.cfg.dt
        try:
            self._rr = rtde_receive.RTDEReceiveInterface(self.host, freq, RECEIVE_VARIABLES)
            self._rc = rtde_control.RTDEControlInterface(self.host, freq)
            if self.gripper is not None:
                self._io = rtde_io.RTDEIOInterface(self.host)
        except RuntimeError as exc:
            raise HardwareError(f"{self.name}: ur_rtde could not connect: {exc}") from None
        self._link_ok = True
        if not self._rc.isProgramRunning():
            raise HardwareError(f"{self.name}: the control script does not run on the controller"
                                " (is the robot in remote control, powered and brakes released?)")
        if not self._rc.setWatchdog(self.cfg.watchdog_hz):
            raise HardwareError(f"{self.name}: the controller refused to arm the RTDE watchdog")
        self._last_new_wall = time.monotonic()
        reading = self._read_raw()
        self._check_faults(reading)
        if self.fault is not None:
            raise HardwareError(f"{self.name}: {self.fault}")
        self.filter = SafetyFilter(self.cfg, reading.q)
        log.info("%s: connected (controller %s), watchdog %g Hz", self.name,
                 ".".join(map(str, self.controller_version)), self.cfg.watchdog_hz)
        return reading

    def _read_raw(self) -> JointReading:
        rr = self._rr
        return JointReading(float(rr.getTimestamp()), np.array(rr.getActualQ(), dtype=float),
                            np.array(rr.getActualQd(), dtype=float))

    def _latch(self, what: str) -> None:
        if self.fault is None:
            self.fault = what
            self.fault_wall = time.monotonic()
            log.error("%s: %s: holding; clear it on the pendant, then restart the run", self.name,
                      what)

    def _latch_unless_safety_stop(self, what: str) -> None:
        """Latch ``what``, or the protective / emergency stop behind it if the receive interface
        reports one within :data:`CAUSE_WAIT_S` (polled every 5 ms)."""
        if self.fault is not None:
            return
        rr = self._rr
        deadline = time.monotonic() + CAUSE_WAIT_S
        while True:
            try:
                if rr.isProtectiveStopped():
                    what = "protective stop"
                    break
                if rr.isEmergencyStopped():
                    what = "emergency stop"
                    break
            except Exception:  # noqa: BLE001 - a dead link: keep the original name
                break
            if time.monotonic() >= deadline:
                break
            time.sleep(0.005)
        self._latch(what)

    def _check_faults(self, r: JointReading) -> None:
        rr, rc = self._rr, self._rc
        now = time.monotonic()
        if not (rr.isConnected() and rc.isConnected()):
            self._link_ok = False
            self._latch("link lost (ur_rtde lost the connection: closed, or no answer "
                        "within its 2.5 s)")
            return
        if r.t != self._last_stamp:
            self._last_stamp = r.t
            self._last_new_wall = now
        elif now - self._last_new_wall > self.cfg.stale_limit_s:
            self._link_ok = False
            self._latch(f"link lost (no new state for {now - self._last_new_wall:.3f} s)")
            return
        if rr.isProtectiveStopped():
            self._latch("protective stop")
        elif rr.isEmergencyStopped():
            self._latch("emergency stop")
        elif not rc.isProgramRunning():
            self._latch_unless_safety_stop("the control script stopped (RTDE watchdog expired, "
                                           "or stopped on the pendant)")

    # ------------------------------------------------------------------ cycle
    def read(self) -> JointReading:
        """The measured state (checks for faults; after one, the last state read)."""
        if self.fault is not None and self._last is not None:
            return self._last
        r = self._read_raw()
        if not np.all(np.isfinite(r.q)):
            self._latch(f"non-finite joint reading {r.q.tolist()}")
            return self._last if self._last is not None else r
        self._check_faults(r)
        self._last = r
        return r

    def command(self, q_d: Any | None, t: float | None = None) -> np.ndarray | None:
        """Offer ``q_d`` stamped ``t`` (None: no new target) and stream one servo command;
        returns the command sent, or None when nothing was sent (a latched fault)."""
        if self.fault is not None or self.filter is None:
            return None
        f = self.filter
        if q_d is not None and not f.offer(q_d, t):
            log.warning("%s: target refused: %s", self.name, f.last_refusal)
            if f.refused_in_row >= self.cfg.refuse_limit:
                self._latch(f"{f.refused_in_row} targets refused in a row (last: "
                            f"{f.last_refusal})")
                self._servo_stop()
                return None
        q_cmd = f.next_command()
        cfg = self.cfg
        try:
            ok = self._rc.servoJ(q_cmd.tolist(), SERVOJ_SPEED, SERVOJ_ACCEL, cfg.dt,
                                 cfg.lookahead_time_s, cfg.gain)
            self._rc.kickWatchdog()
        except RuntimeError as exc:
            self._link_ok = False
            self._latch(f"link lost ({exc})")
            return None
        if not ok:
            self.servoj_refused += 1
            self._check_faults(self._read_raw())
            self._latch_unless_safety_stop("the controller refused servoJ")
            return None
        self.cycles += 1
        return q_cmd

    # ------------------------------------------------------------------ gripper
    def set_gripper(self, closed: bool) -> bool:
        """Send the gripper's close (``True``) or open command, once per change
        (:mod:`dvmc.hardware.gripper`). Nothing is sent after a latched fault (the jaws keep
        what they hold); returns whether a command went out."""
        g = self.gripper
        if g is None or self._io is None or self.fault is not None or closed == self.gripper_closed:
            return False
        level = closed == g.close_high
        try:
            ok = (self._io.setToolDigitalOut(g.pin, level) if g.output == "tool"
                  else self._io.setStandardDigitalOut(g.pin, level))
        except RuntimeError as exc:
            self._link_ok = False
            self._latch(f"link lost (gripper I/O: {exc})")
            return False
        if not ok:
            self._latch(f"the controller refused the gripper output ({g.output} {g.pin})")
            return False
        self.gripper_closed = closed
        self.gripper_commands += 1
        return True

    def object_detected(self) -> bool | None:
        """The gripper's object-detected input (``object_input``), or None without one."""
        g = self.gripper
        if g is None or g.object_input is None or self._rr is None:
            return None
        return bool(self._rr.getDigitalInState(g.object_input)) == g.object_high

    # ------------------------------------------------------------------ end
    def _servo_stop(self) -> None:
        if self._rc is not None and self._link_ok:
            try:
                self._rc.servoStop(self.cfg.stop_decel_rad_s2)
            except RuntimeError:
                self._link_ok = False

    def close(self) -> None:
        """``servoStop`` and ``stopScript`` (while the link is up), then disconnect. Idempotent.

        With a lost or hung link nothing is sent (``ur_rtde`` could block on a silent peer)
        and the interfaces are left to the process's end.
        """
        if self._closed:
            return
        self._closed = True
        rc, rr = self._rc, self._rr
        if rc is None or not self._link_ok:
            return
        try:
            if rc.isProgramRunning():
                rc.servoStop(self.cfg.stop_decel_rad_s2)
                rc.stopScript()
            rc.disconnect()
            rr.disconnect()
            if self._io is not None:
                self._io.disconnect()
        except RuntimeError as exc:  # pragma: no cover - depends on the controller
            log.warning("%s: while stopping: %s", self.name, exc)

    def report(self) -> dict[str, Any]:
        f = self.filter
        return {"host": self.host, "fault": self.fault, "cycles": self.cycles,
                "controller_version": ".".join(map(str, self.controller_version)),
                "targets_refused": f.refused if f else 0,
                "commands_clamped": f.clamped if f else 0,
                "servoj_refused": self.servoj_refused,
                "gripper": None if self.gripper is None else {
                    **self.gripper.to_dict(), "commands": self.gripper_commands,
                    "closed": self.gripper_closed},
                "servo": {"dt": self.cfg.dt, "lookahead_time_s": self.cfg.lookahead_time_s,
                          "gain": self.cfg.gain, "watchdog_hz": self.cfg.watchdog_hz}}
