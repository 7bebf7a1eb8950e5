"""Process plumbing shared by dvmc's long-running processes (agents, arm bridges).

:class:`SignalLatch` turns SIGTERM and SIGINT into a flag: a control loop must not be interrupted
in the middle of a cycle (an arm bridge would leave ``servoJ`` half-sent, an agent would lose its
report), so the handler only records the signal's name and the loop checks
:attr:`SignalLatch.name` at its next safe point, then stops the arm / writes its report and exits.
"""

from __future__ import annotations

import signal
from collections.abc import Sequence
from types import FrameType
from typing import Any


class SignalLatch:
    """A context manager: inside it, ``signals`` (default SIGTERM, SIGINT) set :attr:`name`
    (e.g. ``"SIGTERM"``, the first one received) instead of their default action; on exit the
    previous handlers are restored."""

    def __init__(self, signals: Sequence[signal.Signals] = (signal.SIGTERM, signal.SIGINT)):
        self.name: str | None = None
        self._signals = tuple(signals)
        self._old: dict[signal.Signals, Any] = {}

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        if self.name is None:
            self.name = signal.Signals(signum).name

    def __enter__(self) -> SignalLatch:
        self._old = {s: signal.getsignal(s) for s in self._signals}
        for s in self._signals:
            signal.signal(s, self._on_signal)
        return self

    def __exit__(self, *_exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

