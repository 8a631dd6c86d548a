"""The state the preview law feeds back: a Kalman filter of the measurements on the
controller's model at its estimated weights.

A noisy measurement fed straight to a sliding-mode law is chattered through to the
actuators: with case 2's sensor noise, paper-mode AISMC already bangs the elevator between
its stops. The preview law has what a filter needs: the model, its estimate of the plant
weights with their covariance (:class:`~morphsim.preview.estimator.PlantEstimator`), the
measurement noise's variance (from the same residuals) and the commands it sent. Each
sample predicts the state with the model's step from the last estimate under the last
command, and corrects it towards the measurement with the steady-state Kalman gain of the
step's linearization, refreshed every ``refresh_s``:

* process noise: what the weights' uncertainty makes of one step (``J Sigma J'``, ``J`` the
  step's sensitivity to the weights), plus what the innovations show beyond it (their mean
  square over ``INNOVATION_S`` less the measurement noise: the estimate's covariance is
  optimistic where the noisy states it learns from bias it), at least the noise floor;
* measurement noise: the estimator's, per state.

On noise-free measurements (noise below ``NEGLIGIBLE`` times its floor on every state) the
filter passes the measurement through; with noise it averages over as long as the model is
trusted to.
"""

from __future__ import annotations

import numpy as np

from morphsim.aircraft.dynamics import MorphingState, shape_terms
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.stepper import rk4_held
from morphsim.numerics import FLOAT
from morphsim.preview.weights import perturbation_of
from morphsim.records import Snapshots

__all__ = ["NEGLIGIBLE", "StateFilter"]

#: Below this many times its floor on every state, the measurement noise is negligible and the
#: filter passes the measurement through (1e-6 m/s, 1e-8 rad, 1e-6 m: noise-free
#: measurements; a sensor this good needs no filter).
NEGLIGIBLE = 1e4

#: The time over which the innovations' mean square is averaged, s, and the standard
#: deviations of its scatter beyond which it shows model error.
INNOVATION_S, SIGNIFICANT = 1.0, 3.0
#: Central-difference steps of the step's linearization (m/s, rad, rad/s, rad, m).
_STEPS = np.array((1e-3, 1e-5, 1e-5, 1e-5, 1e-3))


def _step(terms, x, u, dt_s: float) -> np.ndarray:
    """The model's RK4 step of ``dt_s`` from ``x`` under ``u`` held, on ``terms``."""
    return np.array(rk4_held(FLOAT, terms, [float(v) for v in x], dt_s, float(u[0]),
                             float(u[1])))  # fmt: skip


def steady_gain(A: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The steady-state Kalman gain of ``x' = A x + w``, ``y = x + v`` (``w ~ Q``,
    ``v ~ R``): ``L = P (P + R)^-1``, ``P`` the predicted covariance of the discrete Riccati
    equation. Scaled by R's diagonal first, as the states' units span 1e-12 to 1."""
    from scipy.linalg import solve_discrete_are

    d = np.sqrt(np.diag(R))
    S = np.diag(1.0 / d)
    As, Qs, Rs = S @ A @ np.diag(d), S @ Q @ S, S @ R @ S
    P = solve_discrete_are(As.T, np.eye(len(A)), Qs, Rs)
    Ls = P @ np.linalg.inv(P + Rs)
    return np.diag(d) @ Ls @ S


class StateFilter(Snapshots):
    """The Kalman filter of the measured state (module docstring).

    Parameters
    ----------
    params
        The controller's aircraft model (nominal).
    refresh_s
        Time between refreshes of the gain, s.
    """

    def __init__(self, params: AircraftParameters, refresh_s: float = 0.1) -> None:
        self.params, self.refresh_s = params, float(refresh_s)
        self.reset()

    def reset(self) -> None:
        self._terms_key = None
        self.x: np.ndarray | None = None
        self.gain: np.ndarray | None = None
        self._since_s = 0.0
        self._innovation = np.zeros(5)  # the innovations' mean square, per state

    def get_state(self) -> dict:
        return {"x": None if self.x is None else np.array(self.x, float),
                "gain": None if self.gain is None else self.gain.copy(),
                "since_s": self._since_s, "innovation": self._innovation.copy()}  # fmt: skip

    def set_state(self, state: dict) -> None:
        self.x = None if state["x"] is None else np.array(state["x"], float)
        self.gain = None if state["gain"] is None else np.array(state["gain"], float)
        self._since_s = float(state["since_s"])
        self._innovation = np.array(state["innovation"], float)

    def update(self, y, u, morph: MorphingState, dt_s: float, estimator) -> np.ndarray:
        """The filtered state at a sample whose measurement is ``y``, ``u`` the command held
        over the step before it (from the shape ``morph``), ``estimator`` the
        :class:`~morphsim.preview.estimator.PlantEstimator` of the moment. The first call
        returns the measurement."""
        if self.x is None or estimator.noise_below(NEGLIGIBLE):
            # The measurement as it is (the caller's sequence, never changed in place).
            self.x, self.gain = y, None
            return y
        y = np.asarray(y, float)
        self.x = np.asarray(self.x, float)
        w = estimator.weights
        key = (tuple(morph), tuple(w))
        if key != self._terms_key:  # constant before and after the morph
            self._terms = shape_terms(self.params, morph, perturbation_of(w))
            self._terms_key = key
        predicted = _step(self._terms, self.x, u, dt_s)
        if self.gain is None or self._since_s >= self.refresh_s * (1.0 - 1e-9):
            self.gain = self._gain(u, dt_s, estimator)
            self._since_s = 0.0
        self._since_s += dt_s
        innovation = y - predicted
        a = min(1.0, dt_s / INNOVATION_S)
        self._innovation = self._innovation + a * (innovation**2 - self._innovation)
        self.x = predicted + self.gain @ innovation
        if not np.all(np.isfinite(self.x)):
            self.x, self.gain = y.copy(), None  # start again from the measurement
        return self.x

    def _gain(self, u, dt_s, estimator) -> np.ndarray:
        """The steady-state gain of the step from the current estimate under ``u`` (on the
        shape terms :meth:`update` holds)."""
        if estimator.windows == 0:
            return np.eye(5)  # no noise measured yet: the measurement as it is
        A = np.empty((5, 5))
        for c in range(5):
            d = np.zeros(5)
            d[c] = _STEPS[c]
            ahead = _step(self._terms, self.x + d, u, dt_s)
            A[:, c] = (ahead - _step(self._terms, self.x - d, u, dt_s)) / (2 * d[c])
        J = np.zeros((5, 4))
        J[: estimator.step_sensitivity.shape[0]] = estimator.step_sensitivity
        floor = estimator.noise_floor**2
        r = estimator.noise_variance
        # What the innovations show beyond the noise is model error the estimate's covariance
        # does not own up to: the process noise whose steady-state prediction error, P ~
        # sqrt(Q R) for Q << R, it would take. Only beyond what the average's own scatter
        # gives (SIGNIFICANT standard deviations of a mean square of white noise over
        # INNOVATION_S): a scatter taken for model error would let the noise through.
        a = min(1.0, dt_s / INNOVATION_S)
        scatter = SIGNIFICANT * np.sqrt(2.0 * a / (2.0 - a))
        shown = np.maximum(self._innovation - r * (1.0 + scatter), 0.0) ** 2 / r
        Q = J @ estimator.covariance @ J.T + np.diag(floor + shown)
        R = np.diag(r)
        try:
            L = steady_gain(A, Q, R)
        except (np.linalg.LinAlgError, ValueError):
            return np.eye(5)
        return L if np.all(np.isfinite(L)) else np.eye(5)
