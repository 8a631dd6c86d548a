"""Sampled control laws of the paper (Section IV) on the TP-scheduled LPV model.

All four laws act on the 7-state deviation model of eqs. (18)-(21),
``x = [dV, dalpha, dq, dtheta, dh, int e_V, int e_h]`` (SI, angles in rad), with
``u = u_trim(lambda, xi) + du``, ``u = [delta_e (rad), delta_T (%)]``:

* :class:`HInfLaw`: the gain-scheduled state feedback ``du = K(p) x`` (LFR-H-infinity, eq. 29).
* :class:`ISMCLaw`: the integral sliding mode law of eq. (52) without adaptation.
* :class:`AISMCLaw`: eq. (52) with the adaptive rates of eqs. (54)-(55).
* :class:`~morphsim.control.smc.SMCLaw` (in its own module): a conventional (non-integral)
  sliding mode law, the paper's baseline of ref. [7].

Scheduling: :class:`~morphsim.control.data.ControllerData` gives ``A(p), B(p), K(p)`` and the
trim at the shape; ``theta_trim = alpha_trim`` and ``q_trim = 0`` (level flight).

Discrete implementation. A sample is :meth:`ControlLaw.evaluate`, a pure function of the
measurements and the law's state, followed by :meth:`ControlLaw.commit`, which makes the state
the one after the period; :meth:`ControlLaw.step` does both. A sample builds ``x`` from the
measurements and the law's own integrators, computes ``du``, adds the trim, saturates to the
actuator limits, and prepares every internal integrator's forward-Euler advance over ``dt``
(the period that follows the sample). A host that evaluates a sample tentatively (a controller
FMU whose inputs change before doStep) evaluates again and commits only the last one.

Arithmetic. The per-sample arithmetic is written once over a math namespace
(:mod:`morphsim.numerics`): on Python floats for one run, on arrays for lanes of a batch
(:meth:`ControlLaw.reset` with ``lanes``). Vectors are tuples of components, matrices tuples of
rows; the scheduled matrices are computed with numpy once per shape, for all lanes at once.

Anti-windup (conditional integration). While a channel is saturated, an integrator is frozen for
the period if its increment would push that channel's command further beyond the limit. "Further"
is judged with the law's linear gain on the integrator: ``K(p)[:, 5:7]`` for the error integrals
under H-infinity, ISMC and AISMC (on the sliding surface they act through the equivalent control
``u_eq = K x``), ``-(S B)^-1 diag(k2 + k1 slope) S[:, 5:7]`` under SMC, and ``g (E B)^-1 F`` for
the integral of ``e`` inside the ISMC/AISMC sliding variable. The AISMC adaptation is also paused
while any channel is saturated (by default), so the estimates do not learn the actuator limit as
a model error.
"""

from __future__ import annotations

import copy
import hashlib
import math
import operator
import sys
from abc import ABC, abstractmethod
from dataclasses import dataclass
from operator import mul, sub
from pathlib import Path
from typing import ClassVar, Literal, NamedTuple

import numpy as np

from morphsim import numerics
from morphsim.aircraft.parameters import check_shape
from morphsim.checks import finite_number
from morphsim.control.data import ControllerData, Scheduled
from morphsim.errors import ComputationError, InputError
from morphsim.numerics import ARRAY, FLOAT
from morphsim.util import bilinear

__all__ = [
    "MAX_CONDITION",
    "MEASUREMENT_NAMES",
    "N_INPUTS",
    "N_STATES",
    "PAPER_AISMC",
    "AISMCGains",
    "AISMCLaw",
    "ControlLaw",
    "HInfLaw",
    "ISMCLaw",
    "IllConditionedError",
    "Sample",
    "checked_inverse",
    "reaching_gain",
]
N_STATES, N_INPUTS = 7, 2
#: Default bound on the condition number of E B and S B.
MAX_CONDITION = 1e8
MEASUREMENT_NAMES = ("V", "alpha", "q", "theta", "h")


class IllConditionedError(ComputationError, np.linalg.LinAlgError):
    """E B (ISMC, AISMC) or S B (SMC) is singular or too badly conditioned to invert."""


# Small linear algebra on tuples: the same code for float components and for lane arrays.
def matvec(M, x) -> tuple:
    """``M x`` for a matrix given as rows and a vector of components (the laws' matrices
    have two rows: that case avoids a generator, since it runs several times a sample)."""
    if len(M) == 2:
        if len(x) == 2:  # 2 x 2: the same sums as below (0 + a + b), without the calls
            (a, b), (c, d) = M
            return 0 + a * x[0] + b * x[1], 0 + c * x[0] + d * x[1]
        return sum(map(mul, M[0], x)), sum(map(mul, M[1], x))
    return tuple(sum(map(mul, row, x)) for row in M)


def _rows(M: np.ndarray, lanes: bool):
    """A scheduled matrix as the kernels take it: rows of floats, or of lane arrays
    (``M`` then has the lanes first)."""
    if not lanes:
        # Tuples, not lists: a tuple of floats leaves the garbage collector's care, and the
        # shared schedule cache keeps thousands of these.
        return tuple(map(tuple, M.tolist()))
    return np.moveaxis(M, 0, -1)


def singular_values_2(ns, M) -> tuple:
    """Largest and smallest singular value of a 2 x n (n >= 2) matrix given as two rows (of
    floats, or of lane arrays), from its 2x2 Gram matrix: closed form, much cheaper than an
    SVD."""
    g00, g11 = sum(map(mul, M[0], M[0])), sum(map(mul, M[1], M[1]))
    g01 = sum(map(mul, M[0], M[1]))
    tr, det = g00 + g11, g00 * g11 - g01 * g01
    big = 0.5 * tr + ns.sqrt(ns.maximum(0.25 * tr * tr - det, 0.0))
    positive = big > 0.0
    small = ns.sqrt(ns.maximum(det, 0.0) / ns.where(positive, big, 1.0))
    return ns.sqrt(big), ns.where(positive, small, 0.0)


def checked_inverse(ns, M, what: str, p, max_condition: float, faults: dict | None = None):
    """Inverse of a 2x2 matrix given as two rows (of floats, or of lane arrays).

    One run: :class:`IllConditionedError` naming the matrix, the shape p = (lambda, xi) and
    the condition number if that exceeds ``max_condition``. Lanes: each bad lane's message goes
    into ``faults`` (lane -> message; the first one kept) and the lane's inverse is NaN, so
    that the lane fails alone.
    """
    (a, b), (c, d) = M
    s_max, s_min = singular_values_2(ns, M)
    cond = ns.where(s_min > 0.0, s_max / ns.where(s_min > 0.0, s_min, 1.0), math.inf)
    if type(cond) is float and cond <= max_condition:  # one run, well conditioned (common)
        det = a * d - b * c
        return ((d / det, -b / det), (-c / det, a / det))
    bad = ~(np.asarray(cond) <= max_condition)
    if bad.any():
        lanes = np.flatnonzero(bad) if bad.ndim else [None]
        for k in lanes:
            pick = (lambda v: v) if k is None else (lambda v, k=k: v[k])
            matrix = [[float(pick(a)), float(pick(b))], [float(pick(c)), float(pick(d))]]
            lam, xi = (float(pick(np.asarray(v))) for v in p)
            message = (
                f"{what} = {matrix} at (lambda, xi) = ({lam:g}, {xi:g}) has condition "
                f"number {float(pick(cond)):.3g} > {max_condition:.3g}; the law cannot invert it"
            )
            if faults is None:
                raise IllConditionedError(message)
            faults.setdefault(int(k), message)
    det = ns.where(bad, math.nan, a * d - b * c) if faults is not None else a * d - b * c
    return ((d / det, -b / det), (-c / det, a / det))


#: Scheduled values shared by every law of one configuration in the process (keyed by
#: :meth:`ControlLaw._configuration`, then by shape): a sweep's runs fly the same morph, and a
#: shape's values cost ~50 us (a 7x7 solve) against a lookup. Bounded: a few MB per law.
#: The dict lives in ``sys``, so that every copy of this module shares it: each FMU carries its
#: own copy of the package and imports it afresh at each instantiation, and a host that runs
#: the FMU again in one process (a scenario's runs in a worker, a benchmark) would otherwise
#: compute every shape again. The key holds a digest of the code that computes the values
#: (:func:`_code_digest`), so copies of different code never share an entry.
_SCHEDULES: dict[tuple, dict] = sys.__dict__.setdefault("_morphsim_law_schedules", {})
_SCHEDULES_PER_LAW = 10_000
_SEEN = True  # the mark of a shape computed once (a singleton: every copy of this module agrees)
_DIGESTS: dict[type, str] = {}


def _code_digest(law_class: type) -> str:
    """A digest of the source of the modules a law's scheduled values come from (this one,
    the design data, the interpolation, the math namespaces and the law's own module); a
    unique name where a source cannot be read (no sharing then)."""
    digest = _DIGESTS.get(law_class)
    if digest is None:
        names = {__name__, ControllerData.__module__, bilinear.__module__, numerics.__name__,
                 law_class.__module__}  # fmt: skip
        h = hashlib.sha1()
        try:
            for name in sorted(names):
                h.update(Path(sys.modules[name].__file__).read_bytes())
            digest = h.hexdigest()[:16]
        except (OSError, TypeError, KeyError, AttributeError):
            digest = f"unread-{id(law_class):x}"
        _DIGESTS[law_class] = digest
    return digest


class Sample(NamedTuple):
    """One evaluated sample: its commands, diagnostics and the law state after the period.

    ``elevator_rad`` and ``throttle_pct`` are the saturated commands (floats, or lane arrays);
    ``diagnostics`` holds vectors as tuples; ``state`` is what :meth:`ControlLaw.commit` sets.
    """

    elevator_rad: object
    throttle_pct: object
    diagnostics: dict
    state: dict


_NOT_FROZEN = (False, False)


def unsaturated(hi, lo) -> bool:
    """One run with no channel beyond a limit (bools; lanes are never "unsaturated" here)."""
    return type(hi[0]) is bool and not (hi[0] or hi[1] or lo[0] or lo[1])


def pushes_further(G, increment, hi, lo) -> tuple:
    """Per integrator i: would its increment move a saturated channel j further out?

    ``G[j][i]`` is the gain from integrator i to channel j; ``hi``, ``lo`` flag the channels
    above and below their limits. Bools, or lane masks. The callers skip it, and the gains,
    when one run is :func:`unsaturated` (the common case: nothing frozen).
    """
    out = []
    for i in (0, 1):
        e0, e1 = G[0][i] * increment[i], G[1][i] * increment[i]
        out.append((hi[0] & (e0 > 0.0)) | (lo[0] & (e0 < 0.0)) | (hi[1] & (e1 > 0.0)) |
                   (lo[1] & (e1 < 0.0)))  # fmt: skip
    return tuple(out)


def integrated(ns, values: tuple, increment: tuple, frozen: tuple) -> tuple:
    """Two integrators advanced by ``increment`` unless ``frozen`` (bools, or lane masks)."""
    if frozen is _NOT_FROZEN:  # one run, nothing frozen: the common case, without selects
        return values[0] + increment[0], values[1] + increment[1]
    return (
        values[0] + ns.where(frozen[0], 0.0, increment[0]),
        values[1] + ns.where(frozen[1], 0.0, increment[1]),
    )


def unit_rows(M: np.ndarray):
    """``M x`` as a picker of components where every row of ``M`` is a unit row (one 1, the
    rest 0: an output matrix that selects states) of two rows or more, else None. Exact:
    ``1 x_k`` plus zeros is ``x_k`` (to the sign of a zero)."""
    picks = []
    for row in np.asarray(M, float):
        ones = np.flatnonzero(row)
        if ones.size != 1 or row[ones[0]] != 1.0:
            return None
        picks.append(int(ones[0]))
    return operator.itemgetter(*picks) if len(picks) > 1 else None  # one row: a bare value


class ControlLaw(ABC):
    """Base class: measurement handling, trim scheduling, saturation and anti-windup.

    Parameters
    ----------
    data
        The scheduled model, gains and trim tables.
    max_condition
        Largest condition number accepted for E B / S B.

    Subclasses implement :meth:`_control` (``du`` from ``x``) and may add per-shape matrices
    (:meth:`_extra`), a sensitivity of ``du`` to the error integrals
    (:meth:`_integral_sensitivity`) and the next values of their own states (:meth:`_update`).
    Their state attributes are listed in ``_STATE`` and reset in :meth:`_reset_law`.
    """

    #: The attributes :meth:`commit` changes (the law's state), besides ``_integrals``.
    _STATE: ClassVar[tuple[str, ...]] = ()

    def __init__(self, data: ControllerData, max_condition: float = MAX_CONDITION) -> None:
        if not isinstance(data, ControllerData):
            raise TypeError(f"data must be a ControllerData, not {type(data).__name__}")
        self.data = data
        self.max_condition = finite_number("max_condition", max_condition)
        self._key = None
        self._sched: Scheduled | None = None
        self._config: tuple | None = None
        self._single: ControlLaw | None = None  # one run's twin, for lanes at one shape
        self.reset()

    # State -------------------------------------------------------------------------------------
    def reset(self, integrals=None, lanes: int | None = None) -> None:
        """Clear the law's states; ``integrals`` = initial (int e_V, int e_h), default zero.

        ``lanes``: run that many independent lanes at once (arrays of lanes in every value;
        see :meth:`evaluate`); None (default) is one run on floats.
        """
        start = np.zeros(2) if integrals is None else np.array(integrals, dtype=float)
        if start.shape != (2,) or not np.all(np.isfinite(start)):
            raise InputError(f"integrals = {integrals!r} must be two finite numbers")
        if lanes is not None and not (isinstance(lanes, int) and lanes >= 1):
            raise InputError(f"lanes = {lanes!r} must be an integer >= 1 or None")
        self.lanes = lanes
        self.ns = FLOAT if lanes is None else ARRAY
        self._limits = (self.data._lower.tolist(), self.data._upper.tolist())
        self._zero = 0.0 if lanes is None else np.zeros(lanes)
        self._integrals = tuple(float(v) + self._zero for v in start)
        self._key, self._sched = None, None
        #: Lanes that failed (lane -> message), e.g. an ill-conditioned E B; their values are
        #: NaN from then on. Always empty for one run, which raises instead.
        self.faults: dict[int, str] = {}
        self._reset_law()

    def _reset_law(self) -> None:  # noqa: B027 (optional hook)
        """Reset subclass states."""

    def _state_names(self) -> tuple[str, ...]:
        return ("_integrals", *self._STATE)

    def get_state(self) -> dict:
        """A copy of everything :meth:`commit` changes: integrators, surfaces, estimates.

        With :meth:`set_state` it lets a host roll the law back (FMI getFMUstate/setFMUstate).
        Vectors come as numpy arrays (lanes last).
        """
        return {k: _exported(getattr(self, k)) for k in self._state_names()}

    def set_state(self, state: dict) -> None:
        """Restore a :meth:`get_state` snapshot (the snapshot itself is not aliased)."""
        unknown = set(state) - set(self._state_names())
        if unknown:
            raise InputError(
                f"state has entries {sorted(unknown)} that {type(self).__name__} lacks"
            )
        for k, v in state.items():
            setattr(self, k, _imported(v, self.lanes))

    def commit(self, sample: Sample) -> None:
        """Make ``sample``'s state the law's: the period after the sample has begun."""
        vars(self).update(sample.state)

    @property
    def integrals(self) -> np.ndarray:
        """Current (int e_V (m), int e_h (m s))."""
        return np.array(self._integrals)

    # Scheduling --------------------------------------------------------------------------------
    def schedule(self, sweep_ratio, span_ratio) -> Scheduled:
        """Scheduled model, trim and law matrices at (lambda, xi) (floats, or lane arrays);
        the last shape is cached."""
        if self.lanes is None:
            key = (sweep_ratio, span_ratio)
            if key == self._key:
                return self._sched
            shared = _SCHEDULES.setdefault(self._configuration(), {})
            sched = shared.get(key)
            if sched is not None and sched is not _SEEN:
                self._key, self._sched = key, sched
                return sched
        else:
            key = (np.array(sweep_ratio, float), np.array(span_ratio, float))
            if self._key is not None and all(
                np.array_equal(a, b) for a, b in zip(key, self._key, strict=True)
            ):
                return self._sched
            lam, xi = key
            if lam.size > 1 and (lam == lam.flat[0]).all() and (xi == xi.flat[0]).all():
                # Every lane at one shape (a sweep that varies the plant or the gains, not
                # the morph): computed once and repeated (the same numbers, bit for bit).
                sched = self._shared(lam, xi)
            else:
                sched = self._scheduled(lam, xi)
            self._key, self._sched = key, sched
            return sched
        sched = self._scheduled(sweep_ratio, span_ratio)
        self._key, self._sched = key, sched
        # Kept once computed a second time (a later run of the morph, in a sweep): a lone run
        # would pay to store what it never reads again, about 2 % of it (the collector's
        # passes over thousands of kept objects), so the first computation only marks the
        # shape as seen. A mark is replaced in place; new marks stop at the bound.
        if key in shared:
            shared[key] = sched
        elif len(shared) < _SCHEDULES_PER_LAW:
            shared[key] = _SEEN
        return sched

    def _scheduled(self, sweep_ratio, span_ratio) -> Scheduled:
        """:meth:`schedule` computed: the design's model and trim, then the law's rows."""
        sched = self.data.schedule(sweep_ratio, span_ratio)
        lanes = self.lanes is not None
        u = sched.u_trim
        sched.rows.update(
            K=_rows(sched.K, lanes),
            u_trim=(u[..., 0], u[..., 1]) if lanes else tuple(u.tolist()),
        )
        extra = self._extra(sched)
        sched.extra.update(extra)
        sched.rows.update(extra)
        return sched

    def _shared(self, lam: np.ndarray, xi: np.ndarray) -> Scheduled:
        """The schedule of lanes that all sit at one shape: one run's (floats, from the shared
        cache), each value repeated over the lanes. Where one run's law refuses the shape (an
        ill-conditioned matrix), the lanes' own computation at it, its faults every lane's."""
        if self._single is None or self._single.lanes is not None:
            single = copy.copy(self)
            single._single = None
            single.reset()  # one run on floats, of the same configuration
            self._single = single
        n, floats = lam.size, True
        try:
            one = self._single.schedule(float(lam.flat[0]), float(xi.flat[0]))
        except IllConditionedError:
            floats = False  # one lane's arrays, below
            faults, self.faults = self.faults, {}
            try:
                one = self._scheduled(lam[:1], xi[:1])
            finally:
                found, self.faults = self.faults, faults
            for message in found.values():
                for lane in range(n):
                    faults.setdefault(lane, message)

        def lanes(v, last: bool) -> np.ndarray:
            # A nested sequence of floats at once, as one array (the kernels index it alike).
            v = np.asarray(v, dtype=float)
            if floats:  # no lane axis yet
                v = v[..., None] if last else v[None]
            return np.repeat(v, n, axis=-1 if last else 0)

        rows = {k: lanes(v, True) for k, v in one.rows.items()}
        return Scheduled(
            lam, xi, *(lanes(a, False) for a in (one.A, one.B, one.K, one.alpha_trim,
                                                  one.u_trim)),
            {k: rows[k] for k in one.extra}, rows,
        )  # fmt: skip

    def _configuration(self) -> tuple:
        """What the law's scheduled values depend on besides the shape: its class, its
        design data and its own per-shape settings (a key of the shared schedule cache)."""
        if self._config is None:
            self._config = (type(self).__name__, _code_digest(type(self)),
                            self.data.fingerprint, self.max_condition)  # fmt: skip
        return self._config

    def _extra(self, sched: Scheduled) -> dict:
        """The law's own per-shape values, as the kernels take them (rows, floats, lanes)."""
        return {}

    def _rows(self, M: np.ndarray):
        """A matrix computed at the shape (lanes first) as the kernels take it."""
        return _rows(M, self.lanes is not None)

    # The sample --------------------------------------------------------------------------------
    def step(
        self,
        t: float,
        dt: float,
        measurements,
        sweep_ratio: float,
        span_ratio: float,
        V_ref: float | None = None,
        h_ref: float | None = None,
    ) -> tuple[float, float, dict]:
        """One sample of the law: :meth:`evaluate` and :meth:`commit`.

        Returns
        -------
        elevator_rad, throttle_pct, diagnostics
            Saturated commands and a dict of per-sample values: ``x`` (7,), ``du`` (2,),
            ``u_command`` (2,) before saturation, ``saturated`` (2,) bool,
            ``integrators_frozen`` (2,) bool, plus the law's own entries (numpy arrays).
        """
        sample = self.evaluate(t, dt, measurements, sweep_ratio, span_ratio, V_ref, h_ref)
        self.commit(sample)
        diag = {k: np.array(v) if isinstance(v, tuple) else v
                for k, v in sample.diagnostics.items()}  # fmt: skip
        return sample.elevator_rad, sample.throttle_pct, diag

    def evaluate(
        self,
        t: float,
        dt: float,
        measurements,
        sweep_ratio,
        span_ratio,
        V_ref=None,
        h_ref=None,
    ) -> Sample:
        """One sample from the measurements and the current state, which it leaves unchanged.

        Parameters
        ----------
        t
            Sample time, s (for the record; the laws are time invariant).
        dt
            Sample period, s (> 0): the integrators advance over it once committed.
        measurements
            Aircraft state ``(V (m/s), alpha (rad), q (rad/s), theta (rad), h (m))``; with
            lanes, five lane arrays.
        sweep_ratio, span_ratio
            Current shape (lambda, xi), inside the envelope.
        V_ref, h_ref
            References; default ``data.V0_mps``, ``data.h0_m``.

        Returns
        -------
        Sample

        Raises
        ------
        ValueError
            Non-finite or misshapen inputs, dt <= 0, a shape outside the envelope (one run;
            lanes are checked by their caller).
        IllConditionedError
            E B or S B is too badly conditioned at this shape.
        """
        d = self.data
        if self.lanes is None:
            y, lam, xi, V_ref, h_ref = self._checked(t, dt, measurements, sweep_ratio,
                                                     span_ratio, V_ref, h_ref)  # fmt: skip
        else:
            y, lam, xi = measurements, sweep_ratio, span_ratio
            V_ref = d.V0_mps if V_ref is None else V_ref
            h_ref = d.h0_m if h_ref is None else h_ref
        ns = self.ns
        sched = self.schedule(lam, xi)
        a = sched.alpha_trim
        ints = self._integrals
        x = (y[0] - V_ref, y[1] - a, y[2], y[3] - a, y[4] - h_ref, ints[0], ints[1])
        du, work = self._control(x, dt, sched)
        u_trim = sched.rows["u_trim"]
        u_cmd = (u_trim[0] + du[0], u_trim[1] + du[1])
        (e_lo, t_lo), (e_hi, t_hi) = self._limits
        hi = (u_cmd[0] > e_hi, u_cmd[1] > t_hi)
        lo = (u_cmd[0] < e_lo, u_cmd[1] < t_lo)
        increment = (dt * x[0], dt * x[4])
        frozen = (
            _NOT_FROZEN  # the gains are not even looked up then: the common case
            if unsaturated(hi, lo)
            else pushes_further(self._integral_sensitivity(x, sched), increment, hi, lo)
        )
        state = self._update(x, dt, sched, hi, lo, work)
        state["_integrals"] = integrated(ns, ints, increment, frozen)
        diag = work["diagnostics"]  # the law's own, then the common ones
        diag["x"], diag["du"], diag["u_command"] = x, du, u_cmd
        diag["saturated"] = (hi[0] | lo[0], hi[1] | lo[1])
        diag["integrators_frozen"] = frozen
        self._late_diagnostics(state, diag)
        return Sample(ns.clip(u_cmd[0], e_lo, e_hi), ns.clip(u_cmd[1], t_lo, t_hi), diag, state)

    def _checked(self, t, dt, measurements, sweep_ratio, span_ratio, V_ref, h_ref):
        """The sample's inputs of one run as floats, or ``ValueError`` naming the bad one."""
        d = self.data
        V_ref = d.V0_mps if V_ref is None else V_ref
        h_ref = d.h0_m if h_ref is None else h_ref
        if (
            type(t) is float
            and type(dt) is float
            and type(sweep_ratio) is float
            and type(span_ratio) is float
            and type(V_ref) is float
            and type(h_ref) is float
            and type(measurements) is list
            and len(measurements) == 5
        ):  # the common case, every sample: one sum tests them all (NaN and inf spoil it)
            try:
                total = t + dt + V_ref + h_ref + sum(measurements)
            except (TypeError, OverflowError):  # not numbers: the checks below name them
                total = None
            if type(total) is float and total - total == 0.0 and dt > 0.0:
                check_shape(sweep_ratio, span_ratio)
                return measurements, sweep_ratio, span_ratio, V_ref, h_ref
        _number("time t", t)
        dt = _number("sample period dt", dt)
        if not dt > 0.0:
            raise InputError(f"sample period dt = {dt!r} s must be > 0")
        try:
            y = [float(v) for v in measurements]
        except (TypeError, ValueError):
            raise InputError(f"measurements {measurements!r} must be 5 numbers") from None
        if len(y) != 5:
            raise InputError(
                f"measurements have shape ({len(y)},); expected (5,) = {MEASUREMENT_NAMES}"
            )
        if sum(y) - sum(y) != 0.0:  # one test for all five: NaN or inf in any
            for name, value in zip(MEASUREMENT_NAMES, y, strict=True):
                if value - value != 0.0:
                    raise InputError(f"measurement {name} = {value!r} is not finite")
        lam = _number("sweep ratio lambda", sweep_ratio)
        xi = _number("span ratio xi", span_ratio)
        check_shape(lam, xi)
        V_ref, h_ref = _number("V_ref", V_ref), _number("h_ref", h_ref)
        return y, lam, xi, V_ref, h_ref

    @abstractmethod
    def _control(self, x: tuple, dt: float, sched: Scheduled) -> tuple[tuple, dict]:
        """``du`` (2 components) and a work dict for the deviation state ``x``; the work dict
        holds the law's ``"diagnostics"`` and whatever :meth:`_update` needs."""

    def _integral_sensitivity(self, x: tuple, sched: Scheduled):
        """Gain (2 x 2 rows) from the error integrals to ``du``; the equivalent control's."""
        K = sched.rows["K"]
        return ((K[0][5], K[0][6]), (K[1][5], K[1][6]))

    def _update(self, x, dt, sched, hi, lo, work) -> dict:
        """The law's own states after the period (a dict of attribute values)."""
        return {}

    def _late_diagnostics(self, state: dict, diag: dict) -> None:  # noqa: B027 (optional hook)
        """Add to ``diag`` the diagnostics known only after :meth:`_update`."""


def _number(name: str, value) -> float:
    """:func:`finite_number`, with a float's common case first (every sample)."""
    if type(value) is float and value - value == 0.0:
        return value
    return finite_number(name, value)


def _exported(value):
    if isinstance(value, tuple):
        return np.array([_exported(v) for v in value])
    if isinstance(value, np.ndarray):
        return value.copy()
    return value


def _imported(value, lanes):
    """A :meth:`ControlLaw.get_state` value back as the kernels hold it."""
    if isinstance(value, (list, tuple)):
        value = np.array(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        if value.ndim == (0 if lanes is None else 1):
            return value.item() if lanes is None else value.copy()
        return tuple(_imported(v, lanes) for v in value)
    return value


class HInfLaw(ControlLaw):
    """Gain-scheduled state feedback ``du = K(p) x`` (the paper's LFR-H-infinity law)."""

    def _control(self, x, dt, sched):
        return matvec(sched.rows["K"], x), {"diagnostics": {}}


@dataclass(frozen=True)
class AISMCGains:
    """Gains of eqs. (52)-(55): mu, delta (1/s with sign(s) := delta s), eta, epsilon."""

    mu: float
    delta: float
    eta: float
    epsilon: float

    def __post_init__(self) -> None:
        for name in ("mu", "delta"):
            if not finite_number(name, getattr(self, name)) > 0.0:
                raise InputError(f"{name} = {getattr(self, name)!r} must be > 0")
        for name in ("eta", "epsilon"):
            if not finite_number(name, getattr(self, name)) >= 0.0:
                raise InputError(f"{name} = {getattr(self, name)!r} must be >= 0")


#: The paper's eq. (71).
PAPER_AISMC = AISMCGains(mu=2.5, delta=200.0, eta=0.15, epsilon=0.10)
Surface = Literal["incremental", "absolute"]
Reaching = Literal["exponential", "euler"]


def reaching_gain(
    rate_per_s, dt: float, reaching: Reaching = "exponential", max_gain_dt: float = 1.0, ns=FLOAT
):
    """Discrete reaching gain g (1/s) with ``s_k+1 = (1 - g dt) s_k`` and whether it was clipped.

    ``"exponential"`` samples ``s' = -rate s`` exactly, ``g dt = 1 - exp(-rate dt)`` in (0, 1)
    for every rate > 0 (never clipped); ``"euler"`` takes ``g = rate``, clipped at
    ``max_gain_dt / dt``. ``ns``: the math namespace of ``rate_per_s`` (lane arrays: ARRAY).
    """
    if reaching == "exponential":
        return -ns.expm1(-rate_per_s * dt) / dt, rate_per_s != rate_per_s  # never clipped
    bound = max_gain_dt / dt
    clipped = rate_per_s > bound
    return ns.where(clipped, bound, rate_per_s), clipped


class ISMCLaw(ControlLaw):
    """Integral sliding mode control, eq. (52) without adaptation.

    Sliding variable (eq. 26) with ``e = C x`` (y_ref = 0 in deviation coordinates)::

        s = -E(p) (x - x(0)) + F int_0^t e dtau,    E(p) = F C (A(p) + B(p) K(p))^-1

    E is eq. (50) corrected (notes.md, "Misprints"): from the matching condition (49),
    ``E (A + B K) = F C``. Computed pointwise from the scheduled TP model, it satisfies the
    condition exactly at every p, so the equivalent control is ``u_eq = K x``. The ``x(0)`` term
    makes ``s(0) = 0``, the standard ISM initialization: the motion starts on the surface and
    the reaching phase is removed.

    Control, with ``sign(s) := delta s`` (eq. 54) and ``f = mu``::

        du = (E B)^-1 [ -E A x + F e + g s ],   g = f delta

    so that ``s' = -E (A x + B du) + F e = -g s`` on the model.

    Parameters
    ----------
    data
        Controller data.
    mu, delta
        Gains of eq. (71): 2.5 and 200 1/s, so g = 500 1/s.
    surface
        How ``-E(p)(x - x(0))`` is formed while p varies:

        * ``"incremental"`` (default): ``int -E(p) dx``, accumulated per sample as
          ``E(p_k-1) (x_k - x_k-1)``. Then ``s' = -E x' + F e`` exactly, as eq. (45) assumes,
          also while morphing, and ``u = K x`` keeps ``s = 0``.
        * ``"absolute"``: ``E(p(t)) (x - x(0))``, eq. (26) read literally. While p varies,
          ``s' = -E' (x - x(0)) - E x' + F e``: the reaching term then reacts to the change of
          E, and ISMC no longer reproduces H-infinity during morphing unless x = x(0).

        Both are identical at a frozen shape.
    reaching
        How the continuous reaching dynamics ``s' = -r s``, ``r = f delta`` (1/s), are sampled:

        * ``"exponential"`` (default): exactly, as the zero-order-hold equivalent
          ``s_k+1 = exp(-r dt) s_k``, i.e. ``g = (1 - exp(-r dt)) / dt``. For every r > 0,
          ``0 < g dt < 1``: the sampled surface never overshoots, and a larger r (AISMC's
          adaptive f) always reaches faster, approaching deadbeat.
        * ``"euler"``: ``g = r`` as printed, ``s_k+1 = (1 - r dt) s_k``, clipped to
          ``g = min(r, max_gain_dt / dt)`` (``gain_clipped`` is reported). With the paper's
          r = 500 1/s and dt = 2 ms, ``r dt = 1`` is deadbeat already, so the adaptive part of
          f cannot act at all at the paper's period.
    max_gain_dt
        Bound on ``g dt`` of the ``"euler"`` form, in (0, 2) (stable below 2, monotone up to 1;
        default 1, deadbeat).
    max_condition
        Largest condition number of E B accepted.

    Notes
    -----
    E exists only where A(p) + B(p) K(p) is nonsingular, which a Hurwitz closed loop guarantees;
    where a real closed-loop eigenvalue approaches 0, ||E|| (diagnostic ``E_norm``) and hence
    the law's sensitivity to model error grow without bound.

    Sampling leaves a residual: over one period the plant moves with the held input, so
    ``s_k+1 - (1 - g dt) s_k`` is O(dt^2) and the ISMC differs from the sampled H-infinity law
    by O(dt) (tests/test_control.py measures it). On a plant integrated by forward Euler at the
    sample period the residual is zero and the two laws coincide to rounding.
    """

    _STATE = ("_P", "_J", "_J_frozen", "_x_prev", "_E_prev", "_x0", "_s", "_g", "_reseat")

    def __init__(
        self,
        data: ControllerData,
        mu: float = PAPER_AISMC.mu,
        delta: float = PAPER_AISMC.delta,
        surface: Surface = "incremental",
        max_gain_dt: float = 1.0,
        max_condition: float = MAX_CONDITION,
        reseat_when_saturated: bool = True,
        reaching: Reaching = "exponential",
    ) -> None:
        self.reseat_when_saturated = bool(reseat_when_saturated)
        self.gains = AISMCGains(mu, delta, 0.0, 0.0)
        if surface not in ("incremental", "absolute"):
            raise InputError(f"surface = {surface!r} is not 'incremental' or 'absolute'")
        self.surface = surface
        if reaching not in ("exponential", "euler"):
            raise InputError(f"reaching = {reaching!r} is not 'exponential' or 'euler'")
        self.reaching = reaching
        g = finite_number("max_gain_dt", max_gain_dt)
        if not 0.0 < g < 2.0:
            raise InputError(f"max_gain_dt = {g!r} must lie in (0, 2) for a stable reaching law")
        self.max_gain_dt = g
        super().__init__(data, max_condition)

    def _reset_law(self) -> None:
        z = self._zero
        self._P = (z, z)  # the -E dx part of s, accumulated
        self._J = (z, z)  # int e dtau
        self._J_frozen = (z != z, z != z)
        self._x_prev: tuple | None = None
        self._E_prev = None
        self._x0: tuple | None = None
        self._s = (z, z)
        self._g = z
        self._reseat = z != z
        d = self.data
        self._F = d.F.tolist()
        self._F_inv = np.linalg.inv(d.F).tolist()
        self._C = d.C.tolist()
        self._C_pick = unit_rows(d.C)  # e = C x: the paper's C picks the error integrals
        self._FC_T = (d.F @ d.C).T

    def _extra(self, sched: Scheduled) -> dict:
        d, ns = self.data, self.ns
        # E (A + B K) = F C, solved as (A + B K)^T E^T = (F C)^T (every lane at once).
        closed = sched.A + sched.B @ sched.K
        try:
            if closed.ndim == 2:  # one shape: no axes to swap
                E = np.linalg.solve(closed.T, self._FC_T).T
            else:
                E = np.swapaxes(np.linalg.solve(np.swapaxes(closed, -1, -2), self._FC_T), -1, -2)
        except np.linalg.LinAlgError:
            raise IllConditionedError(
                f"A + B K is singular at (lambda, xi) = ({sched.sweep_ratio}, "
                f"{sched.span_ratio}): E = F C (A + B K)^-1 does not exist"
            ) from None
        where = (sched.sweep_ratio, sched.span_ratio)
        faults = None if self.lanes is None else self.faults
        EB_inv = checked_inverse(
            ns, self._rows(E @ sched.B), "E B", where, self.max_condition, faults
        )
        E_B2 = self._rows(E @ d.B2)
        if len(E_B2[0]) >= 2:
            EB2_norm = singular_values_2(ns, E_B2)[0]
        else:
            EB2_norm = ns.sqrt(E_B2[0][0] * E_B2[0][0] + E_B2[1][0] * E_B2[1][0])
        E_rows = self._rows(E)
        F = self._F
        (a, b), (c, d) = EB_inv
        # (E B)^-1 F, the sums in the order sum() takes them (0 + first + second)
        G_J = (
            (0 + a * F[0][0] + b * F[1][0], 0 + a * F[0][1] + b * F[1][1]),
            (0 + c * F[0][0] + d * F[1][0], 0 + c * F[0][1] + d * F[1][1]),
        )
        return {
            "E": E_rows,
            "EB_inv": EB_inv,
            "G_J": G_J,  # times g: the integral of e's gain on du
            "EB2_norm": EB2_norm,
            "E_norm": ns.sqrt(sum(sum(map(mul, row, row)) for row in E_rows)),
        }

    def _switching_gain(self, x: tuple, sched: Scheduled, diag: dict):
        """``f`` of eq. (52)/(65), its own diagnostics put in ``diag``; constant mu without
        adaptation."""
        return self.gains.mu + self._zero

    def _control(self, x, dt, sched):
        ns, rows, ex = self.ns, sched.rows, sched.extra
        E = rows["E"]
        if self._x_prev is None:
            x0, P = x, (self._zero, self._zero)
        else:
            x0 = self._x0
            if self.surface == "incremental":
                dP = matvec(self._E_prev, tuple(map(sub, x, self._x_prev)))
                P = (self._P[0] + dP[0], self._P[1] + dP[1])
            else:
                P = matvec(E, tuple(map(sub, x, x0)))
        # Anti-windup of the surface: while an actuator is saturated the applied u differs
        # from the law's, so s' = E B (K x - u) + ... winds up and the reaching term would
        # drive the actuator further into the limit. Re-seat the surface through the current
        # state instead (s = 0), as at t = 0.
        J = self._J
        if self._reseat is not False:  # a bool False (one run, not re-seating) or lane masks
            seated = matvec(self._F_inv, P)
            J = (ns.where(self._reseat, seated[0], J[0]), ns.where(self._reseat, seated[1], J[1]))
        FJ = matvec(self._F, J)
        s = (FJ[0] - P[0], FJ[1] - P[1])
        diag = {}
        f = self._switching_gain(x, sched, diag)
        rate = f * self.gains.delta
        g, clipped = reaching_gain(rate, dt, self.reaching, self.max_gain_dt, ns)
        # Eq. (52), (E B)^-1 [-E A x + F e + g s], rewritten with E (A + B K) = F C, which E
        # satisfies by construction: -E A x + F e = E B K x + F (e - C x), and e = C x. Near
        # the singular trim curve ||E|| reaches 1e5-1e8 and the printed form subtracts two
        # such terms; here only (E B)^-1 = K_I F^-1 (bounded) multiplies s.
        Kx = matvec(rows["K"], x)
        reach = matvec(rows["EB_inv"], (g * s[0], g * s[1]))
        du = (Kx[0] + reach[0], Kx[1] + reach[1])
        s_norm = ns.hypot(s[0], s[1])
        diag["s"], diag["s_norm"], diag["switching_gain"] = s, s_norm, f
        diag["reaching_gain"], diag["reaching_rate"], diag["gain_clipped"] = g, rate, clipped
        diag["E_norm"] = ex["E_norm"]
        return du, {"diagnostics": diag, "P": P, "J": J, "s": s, "g": g, "x0": x0}

    def _update(self, x, dt, sched, hi, lo, work):
        ns, g = self.ns, work["g"]
        e = self._C_pick(x) if self._C_pick is not None else matvec(self._C, x)
        increment = (dt * e[0], dt * e[1])
        if unsaturated(hi, lo):
            frozen = _NOT_FROZEN
        else:
            G = sched.rows["G_J"]
            frozen = pushes_further(((g * G[0][0], g * G[0][1]), (g * G[1][0], g * G[1][1])),
                                    increment, hi, lo)  # fmt: skip
        J = integrated(ns, work["J"], increment, frozen)
        return {
            "_P": work["P"],
            "_J": J,
            "_J_frozen": frozen,
            "_x_prev": x,
            "_E_prev": sched.rows["E"],
            "_x0": work["x0"],
            "_s": work["s"],
            "_g": g,
            "_reseat": self.reseat_when_saturated & (hi[0] | hi[1] | lo[0] | lo[1]),
        }

    def _late_diagnostics(self, state, diag):
        diag["surface_integral"], diag["surface_integral_frozen"] = state["_J"], state["_J_frozen"]

    @property
    def sliding_variable(self) -> np.ndarray:
        """s at the last sample."""
        return np.array(self._s)


class AISMCLaw(ISMCLaw):
    """Adaptive integral sliding mode control, eqs. (52), (54), (55).

    As :class:`ISMCLaw` with the switching gain

        f = mu + A_hat ||E x|| + w_hat ||E B2||,
        A_hat' = eta ||s|| ||E x||,   w_hat' = epsilon ||s|| ||E B2||,   A_hat(0) = w_hat(0) = 0,

    with ``||E x||`` (a vector norm) as in the proof, eqs. (65)-(67), not the printed
    ``||E|| |x|`` (notes.md). Norms are Euclidean (spectral for E B2). The estimates advance by
    forward Euler after each sample and are held while a channel is saturated unless
    ``adapt_when_saturated``. They only grow (eq. 55 has no leakage), so under a persistent
    disturbance they grow without bound; what limits their effect is the sampled reaching law:
    with the default exponential form ``g dt = 1 - exp(-f delta dt) < 1``, so a larger f
    reaches faster but never overshoots (at the paper's mu delta dt = 1, ISMC has g dt = 0.63,
    and AISMC's adaptation moves it towards 1). With ``reaching="euler"`` the printed gain is
    clipped at ``max_gain_dt / dt``, which the paper's mu delta already reaches at 2 ms, so the
    adaptation cannot act there.

    Parameters
    ----------
    data
        Controller data.
    gains
        mu, delta, eta, epsilon; default :data:`PAPER_AISMC` (eq. 71).
    surface, max_gain_dt, max_condition, reaching
        As :class:`ISMCLaw`.
    adapt_when_saturated
        Keep adapting while an actuator is saturated (default False).
    """

    _STATE = (*ISMCLaw._STATE, "A_hat", "w_hat", "_Ex_norm")

    def __init__(
        self,
        data: ControllerData,
        gains: AISMCGains = PAPER_AISMC,
        surface: Surface = "incremental",
        max_gain_dt: float = 1.0,
        adapt_when_saturated: bool = False,
        max_condition: float = MAX_CONDITION,
        reaching: Reaching = "exponential",
    ) -> None:
        if not isinstance(gains, AISMCGains):
            raise TypeError(f"gains must be an AISMCGains, not {type(gains).__name__}")
        self.adapt_when_saturated = bool(adapt_when_saturated)
        super().__init__(
            data, gains.mu, gains.delta, surface, max_gain_dt, max_condition, reaching=reaching
        )
        self.gains = gains

    def _reset_law(self) -> None:
        super()._reset_law()
        self.A_hat = self._zero
        self.w_hat = self._zero
        self._Ex_norm = self._zero

    def _switching_gain(self, x, sched, diag):
        Ex = matvec(sched.rows["E"], x)
        Ex_norm = self.ns.hypot(Ex[0], Ex[1])
        diag["A_hat"], diag["w_hat"], diag["Ex_norm"] = self.A_hat, self.w_hat, Ex_norm
        return self.gains.mu + self.A_hat * Ex_norm + self.w_hat * sched.extra["EB2_norm"]

    def _update(self, x, dt, sched, hi, lo, work):
        state = super()._update(x, dt, sched, hi, lo, work)
        saturated = hi[0] | hi[1] | lo[0] | lo[1]
        ns = self.ns
        adapt = self.adapt_when_saturated | ns.logical_not(saturated)
        diag = work["diagnostics"]
        s_norm, Ex_norm = diag["s_norm"], diag["Ex_norm"]
        gains = self.gains
        rates = (
            dt * gains.eta * s_norm * Ex_norm,
            dt * gains.epsilon * s_norm * sched.extra["EB2_norm"],
        )
        held = _NOT_FROZEN if adapt is True else (ns.logical_not(adapt),) * 2  # True: common
        state["A_hat"], state["w_hat"] = integrated(ns, (self.A_hat, self.w_hat), rates, held)
        state["_Ex_norm"] = Ex_norm
        return state
