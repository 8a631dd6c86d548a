"""What every sampled control law of the paper (Section IV) shares: :class:`ControlLaw`.

Every law acts on the 7-state deviation model of eqs. (18)-(21),
``x = [dV, dalpha, dq, dtheta, dh, int e_V, int e_h]`` (SI, angles in rad), with
``u = u_trim(lambda, xi) + du``, ``u = [delta_e (rad), delta_T (%)]``. The laws themselves are
listed in :mod:`morphsim.control.laws`.

Scheduling: :class:`~morphsim.control.data.ControllerData` gives ``A(p), B(p), K(p)`` and the
trim at the shape; ``theta_trim = alpha_trim`` and ``q_trim = 0`` (level flight). A shape's
values are kept in a cache that every law of one configuration in the process shares.

Discrete implementation. A sample is :meth:`ControlLaw.evaluate`, a pure function of the
measurements and the law's state, followed by :meth:`ControlLaw.commit`, which makes the state
the one after the period; :meth:`ControlLaw.step` does both. A sample builds ``x`` from the
measurements and the law's own integrators, computes ``du``, adds the trim, saturates to the
actuator limits, and prepares every internal integrator's forward-Euler advance over ``dt``
(the period that follows the sample), frozen by the anti-windup of
:mod:`morphsim.control.antiwindup`. A host that evaluates a sample tentatively (a controller
FMU whose inputs change before doStep) evaluates again and commits only the last one.

Arithmetic. The per-sample arithmetic is written once over a math namespace
(:mod:`morphsim.numerics`): on Python floats for one run, on arrays for lanes of a batch
(:meth:`ControlLaw.reset` with ``lanes``). Vectors are tuples of components, matrices tuples of
rows (:mod:`morphsim.control.linalg`); the scheduled matrices are computed with numpy once per
shape, for all lanes at once.

This module is part of the numpy-only core that the FMUs carry (:mod:`morphsim.util`).
"""

from __future__ import annotations

import copy
import hashlib
import math
import sys
from abc import ABC, abstractmethod
from pathlib import Path
from typing import ClassVar, NamedTuple

import numpy as np

from morphsim import numerics
from morphsim.aircraft.parameters import check_shape
from morphsim.checks import finite_number
from morphsim.control.antiwindup import NOT_FROZEN, integrated, pushes_further, unsaturated
from morphsim.control.data import ControllerData, Scheduled
from morphsim.control.linalg import MAX_CONDITION, IllConditionedError
from morphsim.errors import InputError
from morphsim.numerics import ARRAY, FLOAT
from morphsim.util import bilinear

__all__ = ["MEASUREMENT_NAMES", "N_INPUTS", "N_STATES", "ControlLaw", "Sample"]
N_STATES, N_INPUTS = 7, 2
MEASUREMENT_NAMES = ("V", "alpha", "q", "theta", "h")


def _rows(M: np.ndarray, lanes: bool):
    """A scheduled matrix as the kernels take it: rows of floats, or of lane arrays
    (``M`` then has the lanes first)."""
    if not lanes:
        # Tuples, not lists: a tuple of floats leaves the garbage collector's care, and the
        # shared schedule cache keeps thousands of these.
        return tuple(map(tuple, M.tolist()))
    return np.moveaxis(M, 0, -1)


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
    """A digest of the source of the modules a law's behaviour comes from: the shared
    machinery (this module, the linear algebra, the anti-windup, the design data, the
    interpolation, the math namespaces) and every module of the law's class hierarchy; a
    unique name where a source cannot be read (no sharing then)."""
    digest = _DIGESTS.get(law_class)
    if digest is None:
        names = {__name__, IllConditionedError.__module__, integrated.__module__,
                 ControllerData.__module__, bilinear.__module__, numerics.__name__}  # fmt: skip
        # The law's class and each base up to ControlLaw: any of them may change what a
        # shape computes (AISMCLaw's E is ISMCLaw's, in another module's subclass alike).
        names.update(c.__module__ for c in law_class.__mro__ if issubclass(c, ControlLaw))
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
        return self._completed(self.data.schedule(sweep_ratio, span_ratio))

    def designed(self, A: np.ndarray, B: np.ndarray, K: np.ndarray, sweep_ratio: float,
                 span_ratio: float) -> Scheduled:  # fmt: skip
        """A schedule of one run from a model ``A`` (7, 7), ``B`` (7, 2) and a gain ``K``
        (2, 7) designed elsewhere (the preview mode's gains along its plan), with the law's
        own matrices made from them as at a trim; for :meth:`evaluate`'s ``scheduled``. No
        trim in it: it flies with a ``reference``."""
        if self.lanes is not None:
            raise InputError("a designed schedule is one run's: the law has lanes")
        sched = Scheduled(float(sweep_ratio), float(span_ratio), np.asarray(A, float),
                          np.asarray(B, float), np.asarray(K, float), math.nan,
                          np.full(2, math.nan), {})  # fmt: skip
        return self._completed(sched)

    def _completed(self, sched: Scheduled) -> Scheduled:
        """``sched`` with the law's rows and its own per-shape matrices."""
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
        reference=None,
        scheduled: Scheduled | None = None,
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
        reference
            None (the paper's law: about the trim of the current shape), or ``(x_ref, u_ref)``
            for one run: a planned state ``(V (m/s), alpha (rad), q (rad/s), theta (rad),
            h (m))`` and the planned inputs ``(elevator (rad), throttle (%))``, which replace
            the trim state and the trim inputs (the preview mode's two degrees of freedom:
            ``u = u_ref + du(x - x_ref)``). The gains stay the shape's unless ``scheduled``
            is given.
        scheduled
            None (the schedule of the shape), or a :meth:`designed` one to fly instead: its
            model, gain and the law's matrices made from them.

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
        sched = self.schedule(lam, xi) if scheduled is None else scheduled
        ints = self._integrals
        if reference is None:
            a = sched.alpha_trim
            x = (y[0] - V_ref, y[1] - a, y[2], y[3] - a, y[4] - h_ref, ints[0], ints[1])
            u_trim = sched.rows["u_trim"]
        else:
            r, u_trim = reference
            x = (y[0] - r[0], y[1] - r[1], y[2] - r[2], y[3] - r[3], y[4] - r[4], ints[0], ints[1])
        du, work = self._control(x, dt, sched)
        u_cmd = (u_trim[0] + du[0], u_trim[1] + du[1])
        (e_lo, t_lo), (e_hi, t_hi) = self._limits
        hi = (u_cmd[0] > e_hi, u_cmd[1] > t_hi)
        lo = (u_cmd[0] < e_lo, u_cmd[1] < t_lo)
        increment = (dt * x[0], dt * x[4])
        frozen = (
            NOT_FROZEN  # the gains are not even looked up then: the common case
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
