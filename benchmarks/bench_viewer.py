"""Does the live 3D view slow the control loop? And at what rate does it display?

Runs the two-robot task (as ``bench_workcell.py``) for a fixed simulated horizon, alternately
without and with the live view of ``dvmc run --view`` (a :class:`dvmc.sim.live.WorldTap` thread
snapshotting the world at ``--rate`` Hz into ``python -m dvmc.viewer live``, its own process),
and prints for both: the real-time factor (median over repeats) and the wall time per 2 ms cycle
of ``World.step`` (median, p99); for the live runs also the snapshots taken, the time the tap
thread spent copying (it holds the interpreter then), and the frames the viewer process drew
per wall second (its display rate). ``--browser`` also keeps a headless chromium (Debian's,
SwiftShader) connected to the live view, so the viewer really streams to a client (on a 2-core
machine the browser itself takes CPU from the loop: that is measured too, not hidden).

    .venv/bin/python benchmarks/bench_viewer.py [--horizon 10] [--repeats 3] [--rate 30]
                                                [--browser]
"""

from __future__ import annotations

import argparse
import shutil
import time

import numpy as np

from dvmc.sim import World, default_scenario
from dvmc.sim.live import LiveViewerProcess, WorldTap


def one_run(seed: int, horizon: float, live: LiveViewerProcess | None, rate: float,
            on_header=None):
    """One run; with ``live`` the tap sends the header first (``on_header()`` then, e.g. to
    connect a browser), then snapshots while the world runs."""
    world = World(default_scenario(robots=2, seed=seed, max_time_s=horizon))
    per: list[int] = []
    step = world.step

    def timed_step(step=step, per=per) -> None:
        c0 = time.perf_counter_ns()
        step()
        per.append(time.perf_counter_ns() - c0)

    world.step = timed_step
    tap = None
    if live is not None:
        tap = WorldTap(world, live.send, rate)
        live.send(tap.header())  # the viewer is up once this returns
        if on_header is not None:
            on_header()
        tap.start(header=False)
    t0 = time.perf_counter()
    res = world.run()
    wall = time.perf_counter() - t0
    if tap is not None:
        tap.stop()
    return res.t_end / wall, np.asarray(per) / 1e3, tap


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--horizon", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rate", type=float, default=30.0, help="display rate asked [Hz]")
    ap.add_argument("--browser", action="store_true",
                    help="keep a headless chromium connected to the live view")
    args = ap.parse_args()
    World(default_scenario(robots=2, seed=99, max_time_s=0.5)).run()  # warm-up (kernels)
    rows: dict[str, dict[str, list]] = {m: {"rtf": [], "cyc": [], "hz": [], "frames": [],
                                            "snap_us": []} for m in ("off", "live")}
    br: dict = {}
    for k in range(args.repeats):
        for mode in ("off", "live"):
            live = LiveViewerProcess(0, replay_after=False) if mode == "live" else None

            def connect(live=live) -> None:
                if args.browser:
                    _open_browser(live.url, br)

            rtf, cyc, tap = one_run(k, args.horizon, live, args.rate, connect)
            r = rows[mode]
            r["rtf"].append(rtf)
            r["cyc"].extend(cyc)
            if live is not None:
                st = live.end(None)
                live.close()
                r["hz"].append(st["display_hz"])
                r["frames"].append(st["frames_shown"])
                r["snap_us"].append(1e6 * tap.snapshot_s / max(tap.frames, 1))
    if br:
        br["browser"].close()
        br["pw"].stop()
    print(f"two robots, scenario A, 500 Hz, {args.repeats} x {args.horizon:g} simulated s; "
          f"live view asked at {args.rate:g} Hz"
          f"{', a headless chromium connected' if args.browser else ''}")
    for mode, r in rows.items():
        c = np.asarray(r["cyc"])
        print(f"  {'no view  ' if mode == 'off' else 'live view'}: real-time factor median "
              f"{np.median(r['rtf']):.2f}x (min {min(r['rtf']):.2f}x); World.step per cycle "
              f"median {np.median(c):.0f} us, p99 {np.percentile(c, 99):.0f} us")
        if mode == "live":
            print(f"             display rate median {np.median(r['hz']):.1f} Hz (frames shown "
                  f"per run {min(r['frames'])}-{max(r['frames'])}); snapshot copy median "
                  f"{np.median(r['snap_us']):.0f} us per frame (tap thread)")


def _open_browser(url: str, br: dict) -> None:
    from playwright.sync_api import sync_playwright

    exe = shutil.which("chromium")
    if exe is None:
        raise SystemExit("--browser needs Debian's chromium (make browser)")
    if not br:
        br["pw"] = sync_playwright().start()
        br["browser"] = br["pw"].chromium.launch(executable_path=exe, args=[
            "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--use-gl=angle", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader"])
    page = br["browser"].new_page(viewport={"width": 960, "height": 600})
    page.goto(url)
    page.wait_for_selector("canvas", timeout=180_000)


if __name__ == "__main__":
    main()
