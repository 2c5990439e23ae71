"""feedd's own guard against false positive go signals from a decoder.

The drinking paper saw false go detections while the arm moved in front of the user's face. Whatever
the decoder does, feedd refuses a go within a refractory time of the last accepted one and can demand
k go packets within a window before one counts. Cancel is never delayed: it is the safe direction.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from enum import StrEnum

from feedd.inputs.settings import GoGuardConfig


class GoVerdict(StrEnum):
    GO = "go"  # the go counts now
    PENDING = "pending"  # valid, waiting for more packets within the window
    REFRACTORY = "refractory"  # too soon after the last accepted go


class GoGuard:
    def __init__(self, config: GoGuardConfig, now: Callable[[], float]) -> None:
        self._config = config
        self._now = now
        self._last_go: float | None = None
        self._recent: deque[float] = deque()

    def offer_go(self) -> GoVerdict:
        now = self._now()
        if self._last_go is not None and now - self._last_go < self._config.refractory_s:
            return GoVerdict.REFRACTORY
        self._recent.append(now)
        while self._recent and now - self._recent[0] > self._config.confirm_window_s:
            self._recent.popleft()
        if len(self._recent) < self._config.confirm_count:
            return GoVerdict.PENDING
        self._recent.clear()
        self._last_go = now
        return GoVerdict.GO

    def cancelled(self) -> None:
        """A cancel withdraws gos still waiting for confirmation."""
        self._recent.clear()

    @property
    def pending(self) -> int:
        return len(self._recent)
