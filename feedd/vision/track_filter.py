"""Smoothing of a tracked 3D point that does not lag a steadily moving target.

An alpha-beta filter keeps a position and a velocity: it predicts where the point is now from the last
velocity and corrects toward the measurement. A plain moving average lags a head moving at v by about
v times its window; the alpha-beta filter has no steady-state lag at constant velocity and recovers
from a change of velocity within a few frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from feedd.drivers.protocol import FloatArray


@dataclass(frozen=True)
class AlphaBetaParams:
    # Position gain: 1 follows every measurement, lower averages more frames.
    alpha: float = 0.6
    # Velocity gain; alpha^2 / (2 - alpha) (Benedict-Bordner) is critically damped: no overshoot ringing.
    beta: float = 0.6**2 / (2.0 - 0.6)
    # Start afresh after a jump this large (a different face, or a re-detection far away) ...
    reset_distance: float = 0.15  # m
    # ... or after this long without a measurement: the velocity is no longer worth extrapolating.
    reset_after: float = 1.0  # s


class AlphaBetaFilter:
    """Not thread-safe: its owner (the MouthFinder) holds a lock around it."""

    def __init__(self, params: AlphaBetaParams | None = None) -> None:
        self.params = params or AlphaBetaParams()
        self._position: FloatArray | None = None
        self._velocity: FloatArray = np.zeros(3)
        self._stamp = 0.0

    @property
    def initialised(self) -> bool:
        return self._position is not None

    def reset(self) -> None:
        self._position = None
        self._velocity = np.zeros(3)

    def update(self, measurement: FloatArray, stamp: float) -> tuple[FloatArray, FloatArray]:
        """Fold in a measurement taken at ``stamp``; returns the smoothed (position, velocity)."""
        z = np.asarray(measurement, dtype=np.float64)
        dt = stamp - self._stamp
        if self._position is not None and dt == 0.0:
            # The same frame again: nothing new to fold in.
            return self._position.copy(), self._velocity.copy()
        if self._position is None or dt < 0.0 or dt > self.params.reset_after:
            return self._start(z, stamp)
        predicted = self._position + self._velocity * dt
        residual = z - predicted
        if float(np.linalg.norm(residual)) > self.params.reset_distance:
            return self._start(z, stamp)
        self._position = predicted + self.params.alpha * residual
        self._velocity = self._velocity + (self.params.beta / dt) * residual
        self._stamp = stamp
        return self._position.copy(), self._velocity.copy()

    def _start(self, z: FloatArray, stamp: float) -> tuple[FloatArray, FloatArray]:
        self._position = z.copy()
        self._velocity = np.zeros(3)
        self._stamp = stamp
        return self._position.copy(), self._velocity.copy()
