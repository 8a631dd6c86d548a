"""The plant weights learnt from the measurements: recursive least squares on the model's
one-step predictions.

The equations of motion are linear in the four weights (:mod:`morphsim.preview.weights`):
``x' = f_0(x, u, p) + sum_i theta_i f_i(x, u, p)``, ``f_i`` the acceleration the thrust,
the drag, the lift or the aerodynamic moment alone gives (the kernel's loads enter its
right-hand side linearly). Each sample compares the measured state with the model's RK4 step
from the last one, at the current estimate, under the command the controller sent (after
saturation): the residual ``r`` of the V, alpha and q rows is ``J (theta - theta_hat)`` to
first order, ``J = dt [f_D, f_L, f_M, f_T]``. The normal equations gather every sample
since the start, with a weak prior at the nominal weights, so the estimate is exact on
noise-free measurements once the samples span the four directions. Level flight spans three
(the trim balances three equations); the morph brings the fourth (the aerodynamic moment,
nearly zero in trimmed flight, is not).

Each row is weighted by the inverse of its residual's running mean square, so noisy
measurements count for what they are worth.
"""

from __future__ import annotations

import numpy as np

from morphsim.aircraft.dynamics import MorphingState, derivative, shape_terms
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.stepper import rk4_held
from morphsim.numerics import FLOAT
from morphsim.preview.weights import NOMINAL_WEIGHTS, perturbation_of

__all__ = ["PlantEstimator"]

#: The rows the weights act on directly: V (m/s^2), alpha (rad/s), q (rad/s^2).
_ROWS = 3
#: The residual floor of each row over one step (m/s, rad, rad/s): what noise-free data are
#: trusted to (the step's rounding is a thousandth of it).
_FLOOR = np.array((1e-10, 1e-12, 1e-11))
#: The prior about the nominal weights: the three aerodynamic weights share a common factor
#: (one standard deviation 0.5: a dynamic pressure, a wing area or a density off alike), each
#: also varies alone (0.2), and the thrust weight (the engine and the mass, the best-known
#: parts of a model) varies by 0.05.
_PRIOR_COVARIANCE = np.diag([0.2**2, 0.2**2, 0.2**2, 0.05**2])
_PRIOR_COVARIANCE[:3, :3] += 0.5**2
#: The estimate stays within these (a weight of 0 would be no aircraft at all).
_RANGE = (0.05, 20.0)


def _components(terms):
    """The shape terms of nothing (gravity, inertia, morphing alone) and of each load alone:
    drag, lift, moment, thrust."""
    a = terms.aero
    zero = type(a)(*(0.0 for _ in a))
    none = terms._replace(aero=zero, thrust_per_pct=0.0)
    drag = none._replace(aero=zero._replace(CD_0=a.CD_0, CD_alpha=a.CD_alpha))
    lift = none._replace(aero=zero._replace(CL_0=a.CL_0, CL_alpha=a.CL_alpha,
                                            CL_elevator=a.CL_elevator))  # fmt: skip
    moment = none._replace(aero=zero._replace(CM_0=a.CM_0, CM_alpha=a.CM_alpha,
                                              CM_elevator=a.CM_elevator))  # fmt: skip
    thrust = none._replace(thrust_per_pct=terms.thrust_per_pct)
    return none, (drag, lift, moment, thrust)


class PlantEstimator:
    """Recursive least squares of the four plant weights (module docstring).

    Parameters
    ----------
    params
        The controller's aircraft model (nominal parameters).
    """

    def __init__(self, params: AircraftParameters) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.weights = NOMINAL_WEIGHTS.copy()
        # The square-root information form (info = R' R, info theta = R' z), updated by QR:
        # the information spans 1e2 to 1e20, which the normal equations would not solve.
        self._R = np.linalg.cholesky(np.linalg.inv(_PRIOR_COVARIANCE)).T
        self._z = self._R @ NOMINAL_WEIGHTS
        self._mean_square = np.full(_ROWS, np.nan)
        self._count = 0
        self._terms_key = None

    def _absorb(self, J: np.ndarray, y: np.ndarray, w: np.ndarray) -> None:
        """Take in the rows ``y = J theta`` with weights ``w`` (QR of the stacked square-root
        information) and re-solve the estimate."""
        sw = np.sqrt(w)
        A = np.vstack([np.column_stack([self._R, self._z]), sw[:, None] * np.column_stack([J, y])])
        r = np.linalg.qr(A, mode="r")[:4]
        R, z = r[:, :4], r[:, 4]
        if not (np.all(np.isfinite(R)) and np.all(np.abs(np.diag(R)) > 0.0)):
            return
        estimate = np.linalg.solve(R, z)
        if np.all(np.isfinite(estimate)):
            self._R, self._z = R, z
            self.weights = np.clip(estimate, *_RANGE)

    def _terms(self, morph: MorphingState):
        if morph != self._terms_key:
            nominal = shape_terms(self.params, morph, perturbation_of(NOMINAL_WEIGHTS))
            self._nominal = nominal
            self._parts = _components(nominal)
            self._terms_key = morph
        return self._nominal, self._parts

    def start_trimmed(self, x, morph: MorphingState, dt_s: float) -> tuple[float, float]:
        """Learn from a state measured in trimmed flight (``q = 0``, ``theta = alpha``: the
        V, alpha and q rows balance): the weights closest to the prior, and the inputs, for
        which ``x`` is a trim; taken in as three noise-free rows of the normal equations.
        Returns the trim's inputs (elevator rad, throttle %)."""
        x = [float(v) for v in x]
        none_parts = self._terms(morph)[1]

        def balance(z):
            none, parts = none_parts
            e, t = z[4], z[5]
            base = derivative(FLOAT, none, *x, e, t)
            f = np.array([derivative(FLOAT, p, *x, e, t)[:_ROWS] for p in parts]) - np.array(
                base[:_ROWS])  # fmt: skip
            return np.array(base[:_ROWS]) + z[:4] @ f, f.T

        # Gauss-Newton on min |L (theta - 1)|^2 subject to the balance (its KKT system)
        info = self._R.T @ self._R
        z = np.array([*self.weights, 0.0, 10.0])
        for _ in range(20):
            g, F = balance(z)
            G = np.empty((_ROWS, 6))
            G[:, :4] = F
            for c, h in ((4, 1e-6), (5, 1e-4)):
                dz = np.zeros(6)
                dz[c] = h
                G[:, c] = (balance(z + dz)[0] - balance(z - dz)[0]) / (2 * h)
            H = np.zeros((6, 6))
            H[:4, :4] = info
            H[4:, 4:] = 1e-12 * np.eye(2)  # the inputs are free
            K = np.block([[H, G.T], [G, np.zeros((_ROWS, _ROWS))]])
            rhs = np.concatenate([-H @ (z - np.r_[np.ones(4), z[4:]]), -g])
            step = np.linalg.solve(K, rhs)[:6]
            z = z + step
            if np.max(np.abs(step[:4])) < 1e-13:
                break
        g, F = balance(z)
        # The fit is the prior's mean: its rows hold at the fitted inputs, not at the
        # plant's, so they are no data (the steps that follow are).
        self.weights = np.clip(z[:4], *_RANGE)
        self._z = self._R @ self.weights
        return float(z[4]), float(z[5])

    def predict(self, x, u, morph: MorphingState, dt_s: float) -> list[float]:
        """The model's RK4 step of ``dt_s`` from ``x`` under ``u`` at the current estimate."""
        terms = shape_terms(self.params, morph, perturbation_of(self.weights))
        return rk4_held(FLOAT, terms, list(x), dt_s, float(u[0]), float(u[1]))

    def update(self, x_before, u, morph: MorphingState, dt_s: float, x_after) -> np.ndarray:
        """Learn from one step: ``x_before`` and ``x_after`` the measured states (5) at its
        ends, ``u`` the command held over it (elevator rad, throttle %), ``morph`` the shape
        at its start. Returns the new estimate."""
        _, (none, parts) = self._terms(morph)
        x = [float(v) for v in x_before]
        e, t = float(u[0]), float(u[1])
        base = derivative(FLOAT, none, *x, e, t)
        J = np.empty((_ROWS, 4))
        for i, part in enumerate(parts):
            d = derivative(FLOAT, part, *x, e, t)
            for r in range(_ROWS):
                J[r, i] = dt_s * (d[r] - base[r])
        residual = np.asarray(x_after, float)[:_ROWS] - np.asarray(
            self.predict(x, u, morph, dt_s)[:_ROWS])  # fmt: skip
        if not (np.all(np.isfinite(residual)) and np.all(np.isfinite(J))):
            return self.weights  # a step the model cannot explain teaches nothing
        self._count += 1
        sq = residual**2
        ms = self._mean_square
        self._mean_square = np.where(np.isnan(ms), sq, ms + (sq - ms) / min(self._count, 1000))
        w = 1.0 / (self._mean_square + _FLOOR**2)
        self._absorb(J, residual + J @ self.weights, w)
        return self.weights

    @property
    def standard_deviations(self) -> np.ndarray:
        """The estimate's standard deviations (the inverse information's diagonal)."""
        Ri = np.linalg.inv(self._R)
        return np.sqrt(np.sum(Ri**2, axis=1))

    def get_state(self) -> dict:
        return {"weights": self.weights.copy(), "R": self._R.copy(), "z": self._z.copy(),
                "mean_square": self._mean_square.copy(), "count": self._count}  # fmt: skip

    def set_state(self, state: dict) -> None:
        self.weights = np.array(state["weights"], float)
        self._R = np.array(state["R"], float)
        self._z = np.array(state["z"], float)
        self._mean_square = np.array(state["mean_square"], float)
        self._count = int(state["count"])
