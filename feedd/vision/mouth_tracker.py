"""A mouth track that keeps up with a moving head: a constant-velocity Kalman filter, predicted forward.

The scene camera gives a mouth measurement a few times a second (5 Hz in the sim, where each render
costs ~50 ms), and each one is a frame period plus a detection old by the time the spoon uses it: at
the 8 cm/s of a lean toward the spoon, 0.3 s of age is 2.4 cm. The track therefore keeps a position
and a velocity, and ``predict`` answers for any clock time (every control tick, 60 Hz) by moving the
last state forward by its age, so the spoon aims where the mouth is when it gets there.

Why a Kalman filter rather than a fixed-gain alpha-beta: the gains follow the time between
measurements (frames are dropped, the rate changes) and the covariance gives the gate its size.

- Outliers: a measurement farther from the prediction than the gate (``gate_sigma`` standard
  deviations of the innovation, at least ``gate_min_m``, at most ``gate_max_m``) is not folded in, so
  one bad detection
  (the spoon's depth, a face box on the wrong place) does not yank the spoon. When the head really
  moved there, ``reacquire_after`` rejected measurements that agree with each other restart the track
  at the newest one.
- Extrapolation is capped (``max_extrapolation_s``): with the face lost the track holds where it was
  headed instead of sailing on; the speed is capped at what a head does.
- Confidence falls with the age of the last accepted measurement; the stale and lost rules (the
  estimate's age against ``safety.mouth_max_age_s`` and ``face_lost_retreat_s``) stay the callers'.

Pure numpy, no clock of its own: every call is given its time. Not thread-safe (the MouthFinder holds a
lock around it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from feedd.drivers.protocol import FloatArray
from feedd.errors import BadInput, ConfigError


@dataclass(frozen=True)
class MouthTrackerParams:
    # Per-axis std of one mouth measurement: the golden-ratio pixel and its depth jitter by a few mm.
    measurement_std_m: float = 0.004
    # Per-axis std of the head's acceleration (piecewise-constant acceleration model): a lean reaches
    # 10 cm/s in 0.4 s (0.4 m/s^2 peak); larger trusts new measurements more, smaller smooths more
    # (and amplifies less of their noise into the velocity, which the prediction multiplies by the age).
    acceleration_std_mps2: float = 0.3
    # Std of the velocity of a new track: the head's speed is unknown until the second measurement.
    initial_velocity_std_mps: float = 0.10
    # A measurement farther from the prediction than max(gate_sigma * per-axis innovation std,
    # gate_min_m) is an outlier (4 sigma: 0.1 % of good 3-D measurements; one detection 3 cm off must
    # not pull the spoon toward it).
    gate_sigma: float = 4.0
    gate_min_m: float = 0.03
    # ... and anything farther than gate_max_m is one too: the gate widens while no measurement comes
    # (the head may have moved), but a jump this large is taken only once a second frame agrees.
    gate_max_m: float = 0.06
    # This many outliers in a row, each within reacquire_agree_m of the one before, mean the head is
    # there: the track restarts at the newest one.
    reacquire_after: int = 2
    reacquire_agree_m: float = 0.03
    # Without a measurement this long the velocity is worthless: the next one starts a new track.
    reset_after_s: float = 1.0
    # A prediction moves the mouth along its velocity for at most this long past the last measurement.
    max_extrapolation_s: float = 0.35
    # A head moves slower than this; a faster velocity estimate is noise (or a wrong association).
    max_speed_mps: float = 0.5
    # Confidence is full up to this age, then falls linearly to zero at zero_confidence_age_s.
    full_confidence_age_s: float = 0.25
    zero_confidence_age_s: float = 1.0

    def __post_init__(self) -> None:
        positive = {
            "measurement_std_m": self.measurement_std_m,
            "acceleration_std_mps2": self.acceleration_std_mps2,
            "initial_velocity_std_mps": self.initial_velocity_std_mps,
            "gate_sigma": self.gate_sigma,
            "reset_after_s": self.reset_after_s,
            "max_speed_mps": self.max_speed_mps,
            "zero_confidence_age_s": self.zero_confidence_age_s,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"mouth tracker: {name} must be a positive finite number, got {value}")
        for name, value in {
            "gate_min_m": self.gate_min_m,
            "gate_max_m": self.gate_max_m,
            "reacquire_agree_m": self.reacquire_agree_m,
            "max_extrapolation_s": self.max_extrapolation_s,
            "full_confidence_age_s": self.full_confidence_age_s,
        }.items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"mouth tracker: {name} must be a finite number >= 0, got {value}")
        if self.reacquire_after < 1:
            raise ConfigError(
                f"mouth tracker: reacquire_after must be at least 1, got {self.reacquire_after}"
            )
        if self.gate_max_m < self.gate_min_m:
            raise ConfigError(
                f"mouth tracker: gate_max_m ({self.gate_max_m} m) must be at least gate_min_m "
                f"({self.gate_min_m} m)"
            )
        if self.full_confidence_age_s >= self.zero_confidence_age_s:
            raise ConfigError(
                f"mouth tracker: full_confidence_age_s ({self.full_confidence_age_s} s) must be below "
                f"zero_confidence_age_s ({self.zero_confidence_age_s} s)"
            )


@dataclass(frozen=True)
class TrackUpdate:
    """What one measurement did to the track."""

    accepted: bool  # folded in (or started the track); False: gated out as an outlier
    restarted: bool  # the track started afresh at this measurement
    position: FloatArray  # the track's position at the measurement's time (m)
    velocity: FloatArray  # m/s
    innovation_m: float  # distance of the measurement from the prediction (0 for a new track)


@dataclass(frozen=True)
class TrackPrediction:
    position: FloatArray  # where the mouth is at the asked time (m)
    velocity: FloatArray  # m/s
    position_std_m: float  # per-axis std of that position
    age: float  # s since the last accepted measurement
    confidence: float  # 0..1 factor for the age: 1 while fresh, 0 once the face is long lost


class MouthTracker:
    """A constant-velocity Kalman filter of one 3-D point, the same model on every axis."""

    def __init__(self, params: MouthTrackerParams | None = None) -> None:
        self.params = params or MouthTrackerParams()
        self._state: FloatArray | None = None  # 2 x 3: position row, velocity row
        self._covariance = np.zeros((2, 2))  # per axis (the axes are independent and alike)
        self._stamp = 0.0
        self._outliers: list[FloatArray] = []
        self.rejected = 0  # outliers gated out over the track's life (for the status and the bench)

    @property
    def initialised(self) -> bool:
        return self._state is not None

    @property
    def stamp(self) -> float:
        """Clock time of the last accepted measurement."""
        return self._stamp

    def reset(self) -> None:
        self._state = None
        self._outliers.clear()

    def update(self, measurement: FloatArray, stamp: float) -> TrackUpdate:
        """Fold in a mouth measurement taken at clock time ``stamp``."""
        z = np.asarray(measurement, dtype=np.float64).reshape(-1)
        if z.shape != (3,) or not np.all(np.isfinite(z)) or not math.isfinite(stamp):
            raise BadInput(
                f"a mouth measurement must be 3 finite metres at a finite time, got {z} at {stamp}"
            )
        p = self.params
        dt = stamp - self._stamp
        if self._state is None or dt < 0.0 or dt > p.reset_after_s:
            return self._start(z, stamp)
        if dt == 0.0:  # the same frame again: nothing new
            return TrackUpdate(True, False, self._state[0].copy(), self._state[1].copy(), 0.0)
        state, covariance = self._predicted(dt)
        innovation = z - state[0]
        distance = float(np.linalg.norm(innovation))
        innovation_var = covariance[0, 0] + p.measurement_std_m**2
        gate = float(np.clip(p.gate_sigma * math.sqrt(innovation_var), p.gate_min_m, p.gate_max_m))
        if distance > gate:
            return self._reject(z, stamp, state, distance)
        self._outliers.clear()
        gain = covariance[:, 0] / innovation_var  # (2,): position and velocity gains
        state = state + np.outer(gain, innovation)
        state[1] = _capped(state[1], p.max_speed_mps)
        covariance = covariance - np.outer(gain, covariance[0, :])
        self._state, self._covariance, self._stamp = state, 0.5 * (covariance + covariance.T), stamp
        return TrackUpdate(True, False, state[0].copy(), state[1].copy(), distance)

    def predict(self, now: float, lead: float = 0.0) -> TrackPrediction | None:
        """The mouth at clock time ``now + lead`` (lead: how far ahead the caller aims); None before any
        measurement. Extrapolation stops ``max_extrapolation_s`` past the last measurement."""
        if self._state is None:
            return None
        p = self.params
        age = max(0.0, now - self._stamp)
        horizon = min(max(0.0, age + lead), p.max_extrapolation_s)
        state, covariance = self._predicted(horizon) if horizon > 0.0 else (self._state, self._covariance)
        return TrackPrediction(
            position=state[0].copy(),
            velocity=state[1].copy(),
            position_std_m=math.sqrt(max(0.0, float(covariance[0, 0]))),
            age=age,
            confidence=self.confidence(age),
        )

    def confidence(self, age: float) -> float:
        p = self.params
        span = p.zero_confidence_age_s - p.full_confidence_age_s
        return float(np.clip((p.zero_confidence_age_s - age) / span, 0.0, 1.0))

    def _predicted(self, dt: float) -> tuple[FloatArray, FloatArray]:
        assert self._state is not None
        transition = np.array([[1.0, dt], [0.0, 1.0]])
        q = self.params.acceleration_std_mps2**2
        noise = q * np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])
        return transition @ self._state, transition @ self._covariance @ transition.T + noise

    def _start(self, z: FloatArray, stamp: float) -> TrackUpdate:
        p = self.params
        self._state = np.vstack([z, np.zeros(3)])
        self._covariance = np.diag([p.measurement_std_m**2, p.initial_velocity_std_mps**2])
        self._stamp = stamp
        self._outliers.clear()
        return TrackUpdate(True, True, z.copy(), np.zeros(3), 0.0)

    def _reject(self, z: FloatArray, stamp: float, predicted: FloatArray, distance: float) -> TrackUpdate:
        p = self.params
        self.rejected += 1
        if self._outliers and float(np.linalg.norm(z - self._outliers[-1])) > p.reacquire_agree_m:
            self._outliers.clear()  # outliers that scatter are noise, not a head that moved
        self._outliers.append(z)
        if len(self._outliers) >= p.reacquire_after:
            update = self._start(z, stamp)
            return TrackUpdate(True, True, update.position, update.velocity, distance)
        return TrackUpdate(False, False, predicted[0].copy(), predicted[1].copy(), distance)


def _capped(velocity: FloatArray, max_speed: float) -> FloatArray:
    speed = float(np.linalg.norm(velocity))
    return velocity if speed <= max_speed else velocity * (max_speed / speed)
