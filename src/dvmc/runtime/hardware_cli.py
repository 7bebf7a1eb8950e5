"""The hardware subcommands: ``dvmc bridge``, ``dvmc fake-ur`` and ``dvmc launch --hardware``.

    dvmc fake-ur --host 127.0.0.2 [--robot ID SCENARIO-OPTIONS | --q0 Q1,...,Q6]
    dvmc bridge --robot ID --host ADDR --connect EP [--servo-json JSON] [--epoch T] ...
    dvmc launch --hardware HARDWARE.toml [SCENARIO.toml | --robots N ...] [--out DIR]

``dvmc.runtime.cli`` registers them; heavy imports happen only when a command runs.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from dvmc.errors import ConfigError


def _q0_arg(text: str) -> list[float]:
    try:
        q = [float(x) for x in text.split(",")]
    except ValueError:
        raise ConfigError("--q0", text, "must be 6 comma-separated joint angles [rad]") from None
    if len(q) != 6 or not all(math.isfinite(x) for x in q):
        raise ConfigError("--q0", text, "must be 6 finite comma-separated joint angles [rad]")
    return q


def add_hardware_commands(sub: Any, scenario_args: Any) -> None:
    f = sub.add_parser("fake-ur", help="a fake UR controller on one loopback address "
                                       "(RTDE 30004, dashboard 29999, script 30001-30003)")
    f.add_argument("--host", required=True, help="address to serve on, e.g. 127.0.0.2")
    f.add_argument("--q0", default=None, help="start joints Q1,...,Q6 [rad] (default: the "
                                              "start pose of --robot in the scenario)")
    f.add_argument("--robot", type=int, default=1, help="whose start pose (default 1)")
    scenario_args(f)
    f.set_defaults(func=cmd_fake_ur)

    b = sub.add_parser("bridge", help="one UR arm <-> its agent's Zenoh topics (500 Hz servoJ)")
    b.add_argument("--robot", type=int, required=True)
    b.add_argument("--host", required=True, help="the UR controller's address")
    b.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="Zenoh endpoint to connect to (the launcher's)")
    b.add_argument("--run-id", default="default")
    b.add_argument("--key-prefix", default="dvmc")
    b.add_argument("--servo-json", default="{}", help="ServoConfig fields as a JSON object")
    b.add_argument("--epoch", type=float, default=None,
                   help="the run's time origin (unix time; default: now)")
    b.add_argument("--out", default="results/hardware")
    b.add_argument("--max-cycles", type=int, default=None, help=argparse.SUPPRESS)
    b.add_argument("--exit-with-parent", action="store_true", help=argparse.SUPPRESS)
    b.set_defaults(func=cmd_bridge)


def cmd_fake_ur(args: argparse.Namespace) -> int:
    from dvmc.hardware.config import check_host
    from dvmc.hardware.fake_ur import serve

    host = check_host("--host", args.host)
    if args.q0 is not None:
        q0 = _q0_arg(args.q0)
    else:
        from dvmc.runtime.cli import scenario_from_args
        from dvmc.sim.world import initial_configuration

        sc = scenario_from_args(args)
        if args.robot not in {s.id for s in sc.robots}:
            raise ConfigError("--robot", args.robot, f"is not in the scenario "
                              f"({[s.id for s in sc.robots]})")
        q0 = initial_configuration(sc, args.robot)[1].tolist()
    try:
        return serve(host, q0=q0)
    except OSError as exc:
        raise ConfigError("--host", args.host, f"cannot be served ({exc.strerror}; use one "
                          "loopback address per fake, e.g. 127.0.0.2)") from None


def cmd_bridge(args: argparse.Namespace) -> int:
    from dvmc.hardware.bridge import ArmBridge
    from dvmc.hardware.config import check_host
    from dvmc.hardware.driver import ServoConfig
    from dvmc.runtime.common import zenoh_config

    host = check_host("--host", args.host)
    try:
        servo_d = json.loads(args.servo_json)
    except ValueError:
        raise ConfigError("--servo-json", args.servo_json, "is not JSON") from None
    if not isinstance(servo_d, dict):
        raise ConfigError("--servo-json", args.servo_json, "must be a JSON object")
    servo = ServoConfig.from_mapping(servo_d, "servo")
    zcfg = zenoh_config(run_id=args.run_id, listen=["tcp/127.0.0.1:0"], connect=args.connect,
                        key_prefix=args.key_prefix, lockstep=False)
    return ArmBridge(args.robot, host, zcfg, servo=servo, epoch=args.epoch,
                     out_dir=Path(args.out), exit_with_parent=args.exit_with_parent,
                     max_cycles=args.max_cycles).run()


def cmd_launch_hardware(args: argparse.Namespace) -> int:
    from dvmc.hardware.config import load_hardware
    from dvmc.runtime.cli import scenario_from_args
    from dvmc.runtime.hardware import launch_hardware
    from dvmc.runtime.launch import scenario_argv

    hw = load_hardware(args.hardware)
    sc = scenario_from_args(args)
    out = Path(args.out)
    summary = launch_hardware(sc, scenario_argv(args), hw, out, timeout_s=args.timeout,
                              listen=args.listen, run_id=args.run_id)
    print(f"run finished: {summary['blocks_placed']}/{summary['blocks_total']} blocks placed"
          f" ({summary['stop_reason']})")
    for f in summary["faults"]:
        print(f"  arm {f['robot']}: {f['fault']} at t={f['t']:.2f} s")
    for name, a in summary["arms"].items():
        loop = a.get("loop", {})
        per = loop.get("period_ms", {})
        if per:
            print(f"  {name}: {loop['cycles']} servo cycles, period p50 {per['p50']:.3f} ms / "
                  f"p99 {per['p99']:.3f} ms, targets refused {a.get('targets_refused')}, "
                  f"clamped {a.get('commands_clamped')}")
    print(f"outputs written to {out}/")
    return 0
