"""The plant weights learnt from the measurements: recursive least squares on the model's
predictions over windows of samples.

The equations of motion are linear in the four weights (:mod:`morphsim.preview.weights`):
the model at weights ``theta`` is the nominal one with its drag, lift, aerodynamic moment
and thrust scaled by them. Each sample's step is compared with the model's RK4 step from
the measured state before it, at the current estimate, under the command the controller
sent (after saturation). The residuals of a *window* of ``window_s`` are summed: the
measured state's change over the window minus the model's steps from each measured state
along it. For the V, alpha and q rows, that sum is ``J (theta - theta_hat)`` to first order,
``J`` the sum of the steps' sensitivities to the weights (forward differences in the
weights, all the window's steps and weights as lanes of one vectorized RK4 step).

Why windows and not one-step rows: measurement noise enters a one-step residual as the
difference of two samples' noise (sigma sqrt 2) against a signal of one 2 ms step, and
correlates with the step's own sensitivity (both depend on the noisy state before it): on
case 2's sensor noise the one-step rows drifted the weights by 30 to 40 %. Summed over a
window, the noise telescopes to its two ends, the signal grows with the window, and that
correlation shrinks with the square of the steps in it. On noise-free measurements the sum
is as exact as each step.

The normal equations gather every window since the start, with a weak prior at the
nominal weights. Level flight spans three directions (the trim balances three equations);
the morph brings the fourth (the aerodynamic moment, nearly zero in trimmed flight, is not).
Each row is weighted by the inverse of its residual's running mean square, so noisy
measurements count for what they are worth.
"""

from __future__ import annotations

import math

import numpy as np

from morphsim.aircraft.dynamics import NOMINAL, MorphingState, derivative, shape_terms
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.stepper import rk4_held
from morphsim.errors import InputError
from morphsim.numerics import ARRAY, FLOAT
from morphsim.preview.weights import NOMINAL_WEIGHTS, perturbation_of
from morphsim.records import Snapshots

__all__ = ["PlantEstimator"]

#: The rows the weights act on directly: V (m/s^2), alpha (rad/s), q (rad/s^2).
_ROWS = 3
#: The noise floor of each state (m/s, rad, rad/s, rad, m): what noise-free data are trusted
#: to (the step's rounding is a thousandth of it).
_FLOOR = np.array((1e-10, 1e-12, 1e-11, 1e-12, 1e-10))
#: The weights' step of the sensitivities' forward differences.
_STEP = 1e-4
#: The prior about the nominal weights: the three aerodynamic weights share a common factor
#: (one standard deviation 0.5: a dynamic pressure, a wing area or a density off alike), each
#: also varies alone (0.2), and the thrust weight (the engine and the mass, the best-known
#: parts of a model) varies by 0.05.
_PRIOR_COVARIANCE = np.diag([0.2**2, 0.2**2, 0.2**2, 0.05**2])
_PRIOR_COVARIANCE[:3, :3] += 0.5**2
#: The estimate stays within these (a weight of 0 would be no aircraft at all).
_RANGE = (0.05, 20.0)


def _weighted(terms, weights: np.ndarray):
    """Nominal shape terms with the drag, lift, moment and thrust scaled by the lanes'
    weights ``weights`` (..., 4, the last axis the weights; the others broadcast against
    the terms' lanes): the model at those weights (:mod:`morphsim.preview.weights`)."""
    d, lift, m, t = np.moveaxis(weights, -1, 0)
    a = terms.aero
    aero = a._replace(CD_0=d * a.CD_0, CD_alpha=d * a.CD_alpha, CL_0=lift * a.CL_0,
                      CL_alpha=lift * a.CL_alpha, CL_elevator=lift * a.CL_elevator,
                      CM_0=m * a.CM_0, CM_alpha=m * a.CM_alpha,
                      CM_elevator=m * a.CM_elevator)  # fmt: skip
    return terms._replace(aero=aero, thrust_per_pct=t * terms.thrust_per_pct)


def _noise_variance(cumulative: np.ndarray) -> np.ndarray:
    """The variance of each row's measurement noise from a window's cumulative residuals
    (steps, rows): their second differences are ``n[k+1] - 2 n[k] + n[k-1]`` of white noise
    (variance 6 sigma^2) plus a model error that is smooth in time and nearly cancels, so
    a wrong estimate does not pass for noise."""
    steps = np.diff(cumulative, axis=0, prepend=0.0)  # the one-step residuals
    if len(steps) >= 3:
        return np.mean(np.diff(steps, axis=0) ** 2, axis=0) / 6.0
    return np.mean(steps**2, axis=0) / 2.0


def _whitened(rows: np.ndarray) -> np.ndarray:
    """``(I - c 1 1') rows``, ``c = (1 - 1 / sqrt(1 + n)) / n`` for ``n`` rows: rows whose
    noise has the covariance ``I + 1 1'`` (a common term, the noise at the window's start)
    made white."""
    n = len(rows)
    c = (1.0 - 1.0 / math.sqrt(1.0 + n)) / n
    return rows - c * np.sum(rows, axis=0)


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


class PlantEstimator(Snapshots):
    """Recursive least squares of the four plant weights (module docstring).

    Parameters
    ----------
    params
        The controller's aircraft model (nominal parameters).
    window_s
        The window the steps' residuals are summed over, s (0.1: 50 steps of 2 ms); the
        first windows are shorter (3, 6, 12, ... steps).
    """

    def __init__(self, params: AircraftParameters, window_s: float = 0.1) -> None:
        if not (math.isfinite(window_s) and window_s > 0.0):
            raise InputError(f"window_s = {window_s!r} s must be a finite number > 0")
        self.params, self.window_s = params, float(window_s)
        self.reset()

    def reset(self) -> None:
        self.weights = NOMINAL_WEIGHTS.copy()
        # The square-root information form (info = R' R, info theta = R' z), updated by QR:
        # the information spans 1e2 to 1e20, which the normal equations would not solve.
        self._R = np.linalg.cholesky(np.linalg.inv(_PRIOR_COVARIANCE)).T
        self._z = self._R @ NOMINAL_WEIGHTS
        self._mean_square = np.full(5, np.nan)
        self._noise_over_floor = 0.0  # the largest noise in floors: none measured yet
        self._count = 0
        self._step_J = np.zeros((_ROWS, 4))
        self._window: list[tuple] = []  # the steps of the window under way
        self._window_s = 0.0
        self._terms_key = None
        self._still_key, self._still = None, None  # a still shape's terms (_window_terms)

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

    def update(self, x_before, u, morph: MorphingState, dt_s: float, x_after) -> np.ndarray:
        """Take in one step: ``x_before`` and ``x_after`` the measured states (5) at its ends,
        ``u`` the command held over it (elevator rad, throttle %), ``morph`` the shape at its
        start. The estimate moves when a window of ``window_s`` is complete. Returns the
        estimate."""
        row = (*map(float, x_before), float(u[0]), float(u[1]), *map(float, morph),
               float(dt_s), *map(float, x_after))  # fmt: skip
        self._window = [*self._window, row]
        self._window_s += float(dt_s)
        # The first windows are 3, 6, 12, ... steps: the estimate starts moving at once (the
        # trim it sets the reference to should), each window still shows its noise (three
        # steps, two second differences), and the windows reach their length within about
        # twice it.
        if len(self._window) >= 3 * 2**self._count or self._window_s >= self.window_s * (
            1.0 - 1e-9
        ):
            steps = np.array(self._window)
            self._window, self._window_s = [], 0.0
            self._learn(steps)
        return self.weights

    def _window_terms(self, morph: np.ndarray):
        """The nominal shape terms of a window's steps (lanes), or of its one shape (floats,
        kept for the next window) where the shape stands still: before and after a morph,
        two thirds of a flight's windows."""
        if not np.all(morph == morph[0]):
            return shape_terms(self.params, MorphingState(*morph.T), NOMINAL, "derived", ARRAY)
        key = tuple(morph[0].tolist())
        if key != self._still_key:
            self._still = shape_terms(self.params, MorphingState(*key), NOMINAL, "derived")
            self._still_key = key
        return self._still

    def _learn(self, steps: np.ndarray) -> None:
        """Learn from a window's steps (rows of :meth:`update`'s numbers)."""
        n = len(steps)
        x0, u, morph, dt, x1 = (steps[:, :5], steps[:, 5:7], steps[:, 7:13], steps[:, 13],
                                steps[:, 14:])  # fmt: skip
        terms = self._window_terms(morph)
        # Lanes (c, n): the estimate, then the estimate moved by _STEP along each weight (the
        # step is a polynomial of degree four in them; a forward difference is right to 1e-4,
        # and the rows' fixed point, the noise-free truth, does not depend on it), each
        # weight (c, 1) broadcast over the steps, the terms, inputs and steps (n,) over them.
        moves = np.vstack([np.zeros(4), _STEP * np.eye(4)])
        W = (self.weights + moves)[:, None, :]
        c = len(moves)
        with np.errstate(all="ignore"):
            x = [np.broadcast_to(x0[:, k], (c, n)) for k in range(5)]
            stepped = rk4_held(ARRAY, _weighted(terms, W), x, dt, u[:, 0], u[:, 1])
            g = np.stack(stepped, axis=-1) - np.stack(x, axis=-1)
            moved = np.cumsum(g, axis=1)  # (lanes, steps, states): the model's change so far
            J = np.stack([(moved[1 + i] - moved[0])[:, :_ROWS] / _STEP for i in range(4)],
                         axis=-1)  # fmt: skip
            every = np.cumsum(x1 - x0, axis=0) - moved[0]
            residual = every[:, :_ROWS]
        if not (np.all(np.isfinite(every)) and np.all(np.isfinite(J))):
            return  # a window the model cannot explain teaches nothing
        self._count += 1
        self._step_J = J[-1] / n
        sq = _noise_variance(every)
        ms = self._mean_square
        self._mean_square = np.where(np.isnan(ms), sq, ms + (sq - ms) / min(self._count, 100))
        self._noise_over_floor = float(np.sqrt(np.max(self._mean_square / _FLOOR**2)))
        # Each row's noise is the noise at its sample less the one at the window's start,
        # shared by all: covariance sigma^2 (I + 1 1'), whitened by I - c 1 1'.
        y = residual + np.einsum("nrk,k->nr", J, self.weights)
        rows_J, rows_y, rows_w = [], [], []
        for r in range(_ROWS):
            rows_J.append(_whitened(J[:, r, :]))
            rows_y.append(_whitened(y[:, r]))
            rows_w.append(np.full(n, 1.0 / (self._mean_square[r] + _FLOOR[r] ** 2)))
        self._absorb(np.vstack(rows_J), np.concatenate(rows_y), np.concatenate(rows_w))

    def noise_below(self, factor: float) -> bool:
        """Whether the measurement noise is below ``factor`` times its floor on every state
        (before the first window: it is at its floor)."""
        return self._noise_over_floor < factor

    @property
    def noise_variance(self) -> np.ndarray:
        """The measurement noise's variance of each state (V m/s, alpha rad, q rad/s, theta
        rad, h m; squared), from the model's residuals (:func:`_noise_variance`), at least
        its floor's square; the floors' squares before the first window."""
        ms = np.where(np.isnan(self._mean_square), 0.0, self._mean_square)
        return ms + _FLOOR**2

    @property
    def windows(self) -> int:
        """The windows learnt from."""
        return self._count

    @property
    def step_sensitivity(self) -> np.ndarray:
        """The V, alpha and q rows' mean change over one step per unit of each weight, over
        the last window (3, 4; zeros before the first)."""
        return self._step_J

    @property
    def noise_floor(self) -> np.ndarray:
        """The noise floor of each state (:data:`_FLOOR`)."""
        return _FLOOR

    @property
    def covariance(self) -> np.ndarray:
        """The estimate's covariance (the inverse information)."""
        Ri = np.linalg.inv(self._R)
        return Ri @ Ri.T

    @property
    def standard_deviations(self) -> np.ndarray:
        """The estimate's standard deviations (the inverse information's diagonal)."""
        Ri = np.linalg.inv(self._R)
        return np.sqrt(np.sum(Ri**2, axis=1))

    def get_state(self) -> dict:
        return {"weights": self.weights.copy(), "R": self._R.copy(), "z": self._z.copy(),
                "mean_square": self._mean_square.copy(), "count": self._count,
                "window": list(self._window), "window_s": self._window_s,
                "step_J": self._step_J.copy(),
                "noise_over_floor": self._noise_over_floor}  # fmt: skip

    def set_state(self, state: dict) -> None:
        self.weights = np.array(state["weights"], float)
        self._R = np.array(state["R"], float)
        self._z = np.array(state["z"], float)
        self._mean_square = np.array(state["mean_square"], float)
        self._count = int(state["count"])
        self._window = list(state["window"])  # rows of floats, never changed in place
        self._window_s = float(state["window_s"])
        self._step_J = np.array(state["step_J"], float)
        self._noise_over_floor = float(state["noise_over_floor"])
