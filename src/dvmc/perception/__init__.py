"""Hand perception as its own process (MediaPipe 0.10.21 in ``.venv-perception``):
landmarks, world coordinates, ChArUco calibration; see ``python -m dvmc.perception``."""
