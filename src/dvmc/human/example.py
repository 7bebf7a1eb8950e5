"""Generate the example recording ``dvmc/data/example_hand.npz``.

``python -m dvmc.human.example [PATH]`` regenerates it (default: the package's data directory).

The recording is 20 s of a :class:`~dvmc.human.reaching.ReachingHuman` (the brisk style, a
right hand of a person standing at ``(0, -0.6, 0)``) reaching in toward a point 0.15 m above
the grid centre — a robot tool's hold position in Exp. 1 — to within 5 cm, with 2 cm of
jitter, resting after reaches 1, 3, 5…, sampled at 15 Hz (300 frames, times ``k/15`` s).
Frames while the hand is out of the camera's view (parked at the rest pose) are NaN, as a
camera would leave them, so a replay shows the hand disappearing during rests (gaps longer
than 0.2 s). Keypoints are stored as float32 (about 40 kB compressed).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from dvmc.human.reaching import ReachingHuman
from dvmc.human.replay import save_npz
from dvmc.human.style import BRISK

log = logging.getLogger(__name__)

EXAMPLE_PATH = Path(__file__).resolve().parent.parent / "data" / "example_hand.npz"
DURATION_S = 20.0
RATE_HZ = 15.0
SEED = 2107
TARGET = (0.0, 0.0, 0.15)
ANCHOR = (0.0, -0.6, 0.0)


def generate_example(seed: int = SEED, duration_s: float = DURATION_S,
                     rate_hz: float = RATE_HZ) -> tuple[np.ndarray, np.ndarray]:
    """``(t (T,), keypoints (T, 21, 3))`` of the example (NaN frames while not visible)."""
    rng = np.random.default_rng(seed)
    hand = ReachingHuman(1, TARGET, ANCHOR, BRISK, rng, reach_distance_m=0.05, jitter_m=0.02)
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    kp = np.full((n, 21, 3), np.nan)
    for k in range(n):
        if k > 0:
            hand.step(t[k - 1], t[k] - t[k - 1])
        if hand.visible:
            kp[k] = hand.keypoints
    return t, kp


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dvmc.human.example",
                                     description="Regenerate the example hand recording.")
    parser.add_argument("path", nargs="?", default=str(EXAMPLE_PATH),
                        help=f"output .npz (default {EXAMPLE_PATH})")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    t, kp = generate_example()
    out = save_npz(args.path, t, kp, human_id=1)
    log.info("%s: %d frames, %d visible, %d bytes", out, t.size,
             int((~np.isnan(kp).any(axis=(1, 2))).sum()), out.stat().st_size)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
