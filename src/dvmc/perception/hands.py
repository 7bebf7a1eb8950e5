"""MediaPipe hands (``mediapipe==0.10.21``, whose wheel still carries the hand model) on BGR
frames: 21 landmarks per hand, in pixels and as MediaPipe's metric world landmarks.

Handedness convention (pinned by ``tests/test_perception.py``): MediaPipe labels a hand as if
the image were *mirrored* (a selfie view). dvmc reports the person's **anatomical** hand for a
camera that does not mirror (a camera looking at the workcell): MediaPipe's label is flipped,
unless ``mirrored=True`` (a mirrored preview). The OpenCV sample photo ``handSrc.jpg`` (a
palm, thumb up, fingers to the right) is MediaPipe's "Right" and dvmc's ``"left"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dvmc.errors import DvmcError


@dataclass(frozen=True)
class Detection:
    handedness: str          # "left" | "right" (anatomical, see the module docstring)
    mediapipe_label: str     # MediaPipe's own label ("Left" | "Right")
    score: float
    uv: np.ndarray           # (21, 2) pixels
    hand_m: np.ndarray       # (21, 3) MediaPipe world landmarks [m], around the hand centre


class HandDetector:
    """``detect(bgr)`` → list of :class:`Detection` (at most ``max_hands``)."""

    def __init__(self, *, max_hands: int = 2, static: bool = False, mirrored: bool = False,
                 min_confidence: float = 0.5, model_complexity: int = 1) -> None:
        try:
            import mediapipe as mp
        except ImportError:
            raise DvmcError("hand perception needs MediaPipe 0.10.21 in its own environment: "
                            "make perception (then dvmc perceive uses .venv-perception)"
                            ) from None
        self.mirrored = mirrored
        self._hands = mp.solutions.hands.Hands(
            static_image_mode=static, max_num_hands=max_hands,
            model_complexity=model_complexity, min_detection_confidence=min_confidence,
            min_tracking_confidence=min_confidence)

    def detect(self, bgr: np.ndarray) -> list[Detection]:
        import cv2

        h, w = bgr.shape[:2]
        res = self._hands.process(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        out: list[Detection] = []
        if not res.multi_hand_landmarks:
            return out
        for lm, wl, hd in zip(res.multi_hand_landmarks, res.multi_hand_world_landmarks,
                              res.multi_handedness, strict=True):
            c = hd.classification[0]
            label = c.label
            anat = label.lower() if self.mirrored else ("left" if label == "Right" else "right")
            uv = np.array([[p.x * w, p.y * h] for p in lm.landmark])
            hand_m = np.array([[p.x, p.y, p.z] for p in wl.landmark])
            out.append(Detection(anat, label, float(c.score), uv, hand_m))
        return out

    def close(self) -> None:
        self._hands.close()
