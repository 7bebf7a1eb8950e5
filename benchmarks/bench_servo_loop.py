"""The 500 Hz servoJ streaming loop of one arm's bridge (``dvmc bridge``) against the project's
fake UR controller (``dvmc fake-ur``), each its own process on loopback: ur_rtde receive +
safety filter + servoJ + watchdog kick + the JointState publish on Zenoh, every 2 ms.

Prints the loop period's median and p99 (target: 2 ms), the per-cycle compute time and the late
cycles (a cycle that started more than one period late), from the bridge's own report.

    .venv/bin/python benchmarks/bench_servo_loop.py [--seconds 10] [--host 127.0.17.2]
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dvmc.hardware import rtde_protocol as rp


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--host", default="127.0.17.2")
    args = ap.parse_args()
    cycles = int(round(args.seconds / 0.002))
    fake = subprocess.Popen([sys.executable, "-m", "dvmc.cli", "fake-ur", "--host", args.host,
                             "--q0=0,-1.9,1.9,-1.571,-1.571,0"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 60
        while True:
            try:
                rp.probe(args.host, 0.5)
                break
            except rp.ProbeError:
                if time.monotonic() > end or fake.poll() is not None:
                    print("the fake controller did not come up", file=sys.stderr)
                    return 1
                time.sleep(0.05)
        with tempfile.TemporaryDirectory() as out:
            r = subprocess.run([sys.executable, "-m", "dvmc.cli", "bridge", "--robot", "1",
                                "--host", args.host, "--max-cycles", str(cycles), "--out", out],
                               capture_output=True, text=True, timeout=args.seconds + 120)
            rep = json.loads((Path(out) / "runtime" / "arm_1.json").read_text())
    finally:
        fake.send_signal(signal.SIGTERM)
        fake.wait(10)
    if r.returncode != 0 or rep["fault"]:
        print(f"bridge failed: {rep['exit_reason']} {rep['fault']}", file=sys.stderr)
        return 1
    loop = rep["loop"]
    per, comp = loop["period_ms"], loop["compute_ms"]
    print(f"servo streaming loop, {loop['cycles']} cycles ({args.seconds:g} s at 500 Hz):")
    print(f"  period   median {per['p50']:.3f} ms   p99 {per['p99']:.3f} ms   max "
          f"{per['max']:.3f} ms   (target 2.000 ms)")
    print(f"  compute  median {comp['p50']:.3f} ms   p99 {comp['p99']:.3f} ms")
    print(f"  late cycles (> 1 period late): {loop['late_cycles']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
