"""The preview mode of a law: a plan through the commanded morph as the feedforward, the
paper's law as the feedback about it.

Two degrees of freedom. The feedforward is a plan ``(x_plan(t), u_plan(t))`` of the
controller's own model at its current estimate of the plant weights
(:class:`~morphsim.preview.estimator.PlantEstimator`):

* before the morph's window, the trim of the first shape;
* in the window (the morph's start to ``settle_s`` after its end), the minimax plan of the
  bound's problem, made at the window's start from the nominal plan (the bound solver's, on
  the nominal model, carried as a resource) by sequential linear programming
  (:func:`~morphsim.preview.replan.converge`), and re-planned every ``replan_blocks`` blocks
  from the measured state at the estimate of the moment;
* after it, the trim of the last shape.

The feedback is one of the paper's laws (surface, adaptation, anti-windup unchanged), acting
on ``x - x_plan(t)``, with ``u = u_plan(t) + du`` saturated as in the paper's mode
(:meth:`~morphsim.control.base.ControlLaw.evaluate`'s ``reference``). Its model and gain are
not the trim schedule's ``A(p), B(p), K(p)`` but designed where it flies
(:mod:`morphsim.preview.gains`): LQR gains on the estimated model linearized along the plan
(made with each plan), and at the estimated trims before and after the window; the law's own
matrices (E, S A, ...) follow from them as at a trim.

The preview law knows the schedule and the nominal model; it learns the plant only from the
measurements and its own commands.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from morphsim.aircraft.dynamics import MorphingState, shape_terms
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.trim import operating_point
from morphsim.control.base import ControlLaw, Sample
from morphsim.control.schedule import MorphingSchedule, morph_at
from morphsim.errors import ComputationError, InputError
from morphsim.numerics import FLOAT
from morphsim.preview.blocks import BlockPlant
from morphsim.preview.estimator import PlantEstimator
from morphsim.preview.gains import PlanGains, jacobians, lqr, plan_gains
from morphsim.preview.observer import StateFilter
from morphsim.preview.replan import Plan, converge, sample_states
from morphsim.preview.weights import perturbation_of
from morphsim.records import value_equality

__all__ = ["MODES", "NominalPlan", "PreviewLaw", "plan_key"]

#: The controller modes: the paper's laws about the trim, and the morph preview.
MODES = ("paper", "preview")
#: The plan's input holds (s) and its window past the morph's end (s): the bound's.
HOLD_S, SETTLE_S = 0.1, 10.0
#: Standard deviations beyond which a change stands out of the noise (a re-plan's start, its
#: trigger).
SIGNIFICANT = 3.0


def plan_key(schedule: MorphingSchedule, step_s: float) -> str:
    """The name of the nominal plan of ``schedule`` at communication steps of ``step_s``
    (what a controller FMU looks for in its resources/plans): a digest of the numbers."""
    s = schedule
    text = repr((s.start_s, s.duration_s, *s.start, *s.end, s.profile, float(step_s), HOLD_S,
                 SETTLE_S))  # fmt: skip
    return hashlib.sha1(text.encode()).hexdigest()[:20]


@value_equality
@dataclass(frozen=True)
class NominalPlan:
    """The nominal model's plan through one schedule's window: ``t0_s`` its start, ``step_s``
    the communication step, ``per`` steps per block, ``x`` (K + 1, 5) the nodes and ``u``
    (K, 2) the held inputs (SI)."""

    t0_s: float
    step_s: float
    per: int
    x: np.ndarray
    u: np.ndarray
    schedule: MorphingSchedule = field(default_factory=MorphingSchedule)

    @property
    def blocks(self) -> int:
        return len(self.u)

    @property
    def end_s(self) -> float:
        return self.t0_s + self.blocks * self.per * self.step_s

    def save(self, path) -> None:
        s = self.schedule
        np.savez(path, t0_s=self.t0_s, step_s=self.step_s, per=self.per, x=self.x, u=self.u,
                 schedule=np.array([s.start_s, s.duration_s, *s.start, *s.end]),
                 profile=np.array(s.profile))  # fmt: skip

    @classmethod
    def load(cls, path) -> NominalPlan:
        with np.load(path) as z:
            start_s, duration_s, l0, x0, l1, x1 = (float(v) for v in z["schedule"])
            schedule = MorphingSchedule(start_s, duration_s, (l0, x0), (l1, x1),
                                        str(z["profile"]))  # fmt: skip
            return cls(float(z["t0_s"]), float(z["step_s"]), int(z["per"]), np.array(z["x"]),
                       np.array(z["u"]), schedule)  # fmt: skip


@dataclass(eq=False)
class _Trim:
    """A cached trim of the estimated plant: its ``state`` and ``inputs`` as floats (a numpy
    scalar in the law's state would slow every later sample), the weights ``made_at``, the
    estimate last ``seen`` to match (by reference: the estimate is rebound, never changed in
    place) and the feedback's ``schedule`` there, made when first flown."""

    state: tuple
    inputs: tuple
    made_at: np.ndarray
    seen: np.ndarray
    schedule: object = None


class PreviewLaw:
    """A paper law (``feedback``) flown about a plan through the schedule (module docstring).

    Parameters
    ----------
    feedback
        One run's paper law (floats, no lanes).
    params
        The controller's aircraft model (nominal).
    plan
        The nominal plan of the schedule the run flies.
    replan_blocks
        Blocks between re-plans from the measured state (5: every 0.5 s).
    """

    def __init__(
        self,
        feedback: ControlLaw,
        params: AircraftParameters,
        plan: NominalPlan,
        replan_blocks: int = 5,
        first_programs: int = 8,
        programs: int = 2,
        replan_weights: float = 1e-6,
        replan_fraction: float = 0.05,
        replan_floor: float = 1e-6,
        max_surface_norm: float = 1e3,
        offset_time_s: float = 0.05,
    ) -> None:
        if feedback.lanes is not None:
            raise InputError("the preview mode flies one run: its feedback law has no lanes")
        if not (isinstance(replan_blocks, int) and replan_blocks >= 1):
            raise InputError(f"replan_blocks = {replan_blocks!r} must be an integer >= 1")
        self.feedback, self.params, self.nominal = feedback, params, plan
        if hasattr(feedback, "max_surface_norm"):
            # An integral sliding surface, E = F C (A + B K)^-1 of the trim model: where a
            # closed-loop eigenvalue of that model nears zero (the singular curve), ||E|| rises
            # from 20-80 to 4e4 within 0.2 s and the surface stops describing the flight about
            # the plan; it is re-seated there, as while saturated (docs/controller_design.md).
            feedback.max_surface_norm = max_surface_norm
        self.replan_blocks, self.first_programs, self.programs = (
            replan_blocks, first_programs, programs)  # fmt: skip
        self.offset_time_s = float(offset_time_s)
        self.replan_weights, self.replan_fraction, self.replan_floor = (
            replan_weights, replan_fraction, replan_floor)  # fmt: skip
        d = feedback.data
        self._low = np.array([d.elevator_limits_rad[0], d.throttle_limits_pct[0]])
        self._high = np.array([d.elevator_limits_rad[1], d.throttle_limits_pct[1]])
        self.estimator = PlantEstimator(params)
        self.filter = StateFilter(params)
        self.reset()

    # State -------------------------------------------------------------------------------------
    def reset(self) -> None:
        self.feedback.reset()
        self.estimator.reset()
        self.filter.reset()
        self._plan: Plan | None = None
        self._gains: PlanGains | None = None  # the plan's gains
        self._flying: tuple = (None, None)  # the plan and gains flown and their lists (_flown)
        self._plan_weights = self.estimator.weights.copy()  # the estimate the plan was made at
        self._last: tuple | None = None  # (t, y, u) of the last committed sample
        self._offset = [0.0] * 5  # the measured deviation from the plan, averaged (floats)
        self._failed: dict | None = None  # a failed re-plan of the sample being evaluated
        self._trims: dict = {}
        self.replans: list[dict] = []

    def get_state(self) -> dict:
        """Everything :meth:`commit` changes, as numbers, arrays, lists and dicts."""
        return {"feedback": self.feedback.get_state(), "estimator": self.estimator.get_state(),
                "filter": self.filter.get_state(),
                "plan": None if self._plan is None else asdict(self._plan),
                "gains": None if self._gains is None else asdict(self._gains),
                "last": None if self._last is None else [self._last[0], list(self._last[1]),
                                                         list(self._last[2])],
                "plan_weights": self._plan_weights.copy(),
                "offset": list(self._offset),
                "replans": [dict(r) for r in self.replans]}  # fmt: skip

    def set_state(self, state: dict) -> None:
        self.feedback.set_state(state["feedback"])
        self.estimator.set_state(state["estimator"])
        self.filter.set_state(state["filter"])
        p = state["plan"]
        self._plan = None if p is None else Plan(int(p["first"]), np.asarray(p["x"], float),
            np.asarray(p["u"], float), np.asarray(p["path"], float), float(p["s"]),
            int(p["programs"]), float(p["wall_time_s"]))  # fmt: skip
        g = state["gains"]
        self._gains = None if g is None else PlanGains(
            np.asarray(g["samples"], int), np.asarray(g["K"], float), np.asarray(g["A"], float),
            np.asarray(g["B"], float), tuple(int(b) for b in g["refined"]))  # fmt: skip
        last = state["last"]
        self._last = None if last is None else (float(last[0]), list(last[1]), tuple(last[2]))
        self._plan_weights = np.asarray(state["plan_weights"], float)
        self._offset = [float(v) for v in state["offset"]]
        self.replans = [dict(r) for r in state["replans"]]

    # The plan ----------------------------------------------------------------------------------
    def _trim(self, shape: tuple[float, float], V_ref: float, h_ref: float) -> _Trim:
        """The estimated plant's trim at ``shape`` (cached per estimate)."""
        # A trim costs a millisecond, and the estimate creeps by rounding once converged:
        # the trim of weights within 1e-7 of the estimate (a trim then within about 1e-8 rad).
        w = self.estimator.weights
        key = (shape, V_ref, h_ref)
        hit = self._trims.get(key)
        if hit is not None and hit.seen is not w:  # the estimate rebound since: compared
            if np.max(np.abs(hit.made_at - w)) > 1e-7:
                hit = None
            else:
                hit.seen = w
        if hit is None:
            p = operating_point(self.params, *shape, V_ref, h_ref, perturbation_of(w))
            hit = _Trim(tuple(map(float, p.state)), (float(p.elevator_rad), float(p.throttle_pct)),
                        w.copy(), w)  # fmt: skip
            if len(self._trims) > 64:
                self._trims.clear()
            self._trims[key] = hit
        return hit

    def _trim_reference(self, shape: tuple[float, float], V_ref: float, h_ref: float):
        """The estimated trim at ``shape`` (state, inputs) and the schedule the feedback flies
        there: the LQR gain of the estimated model at that trim (cached with the trim)."""
        hit = self._trim(shape, V_ref, h_ref)
        if hit.schedule is None:
            morph = MorphingState(*shape, 0.0, 0.0, 0.0, 0.0)
            terms = shape_terms(self.params, morph, perturbation_of(self.estimator.weights),
                                "derived")  # fmt: skip
            A, B = jacobians(terms, np.array([hit.state]), np.array([hit.inputs]))
            hit.schedule = self.feedback.designed(A[0], B[0], lqr(A, B)[0], *shape)
        return hit.state, hit.inputs, hit.schedule

    def _flown(self, plan: Plan, gains: PlanGains) -> tuple:
        """The plan's states and inputs at its samples and each sample's gain node, as
        Python lists (a sample's lookups without numpy), and the designed schedules of the
        nodes, made as first flown; kept for the plan and gains of the moment."""
        if self._flying[0] is not plan or self._flying[1] is not gains:
            states = sample_states(plan)
            samples = plan.first * self.nominal.per + np.arange(len(states))
            self._flying = (plan, gains, states.tolist(), plan.u.tolist(),
                            gains.nodes(samples).tolist(), {})  # fmt: skip
        return self._flying[2:]

    def _node_schedule(self, gains: PlanGains, node: int, cache: dict):
        """The schedule the feedback flies at the gains' ``node``: designed from its model
        and gain (kept in ``cache``)."""
        sched = cache.get(node)
        if sched is None:
            n = self.nominal
            morph = n.schedule(n.t0_s + n.step_s * float(gains.samples[node]))
            sched = self.feedback.designed(gains.A[node], gains.B[node], gains.K[node],
                                           morph.sweep_ratio, morph.span_ratio)  # fmt: skip
            cache[node] = sched
        return sched

    def _replan(self, block: int, V_ref: float, h_ref: float) -> Plan:
        nominal = self.nominal
        first = self._plan is None
        if first:
            x_nodes, u_nodes = nominal.x[block:], nominal.u[block:]
        else:
            k = block - self._plan.first
            x_nodes, u_nodes = self._plan.x[k:], self._plan.u[k:]
        plant = BlockPlant(self.params, nominal.schedule, nominal.t0_s, nominal.step_s,
                           nominal.per, nominal.blocks,
                           perturbation_of(self.estimator.weights))  # fmt: skip
        x_end = self._trim(nominal.schedule.end, V_ref, h_ref).state
        start = self._start(block, V_ref, h_ref)
        plan = converge(plant, x_nodes, u_nodes, start, np.asarray(x_end),
                        (V_ref, h_ref), self._low, self._high, first=block,
                        programs=self.first_programs if first else self.programs)  # fmt: skip
        return plan, plan_gains(plant, plan)

    def _planned(self, block: int, V_ref: float, h_ref: float) -> np.ndarray:
        """The state the current plan has at the start of ``block`` (before the first plan:
        the trim of the first shape)."""
        if self._plan is None:
            return np.asarray(self._trim(self.nominal.schedule.start, V_ref, h_ref).state)
        return self._plan.x[block - self._plan.first]

    def _offset_noise(self) -> np.ndarray:
        """The standard deviation of the averaged offset that the measurement noise alone
        gives (per state; the noise from the estimator's residuals)."""
        a = -math.expm1(-self.nominal.step_s / self.offset_time_s)
        return np.sqrt(self.estimator.noise_variance * a / (2.0 - a))

    def _start(self, block: int, V_ref: float, h_ref: float) -> np.ndarray:
        """Where a re-plan starts: the plan's state plus the measured deviation from it,
        averaged over the last ``offset_time_s`` (a noisy measurement is no state to plan a
        minimax manoeuvre from; a noise-free one is averaged to within its lag), each state's
        deviation taken only where it stands out of what noise averages to
        (``SIGNIFICANT`` standard deviations): a minimax plan from a start the noise moved
        swings the inputs to undo the noise, and the feedback flies those swings."""
        measured = np.array(self._offset)
        offset = np.where(np.abs(measured) > SIGNIFICANT * self._offset_noise(), measured, 0.0)
        return self._planned(block, V_ref, h_ref) + offset

    def _due(self, plan: Plan | None, block: int) -> bool:
        """A re-plan is due at the window's start and then, every ``replan_blocks`` blocks,
        where a weight of the estimate has moved since the plan was made by more than
        ``replan_weights`` and ``SIGNIFICANT`` of its standard deviations, or the measured V
        or h has left the plan by more than ``replan_fraction`` of the plan's own s (at
        least ``replan_floor``, m/s and m, and ``SIGNIFICANT`` standard deviations of the
        noise on the averaged offset)."""
        if plan is None:
            return True
        if (block - plan.first) % self.replan_blocks:
            return False
        sd = self.estimator.standard_deviations
        moved = np.abs(self.estimator.weights - self._plan_weights)
        if np.any(moved > np.maximum(self.replan_weights, SIGNIFICANT * sd)):
            return True
        noise = SIGNIFICANT * self._offset_noise()
        limit = max(self.replan_fraction * plan.s, self.replan_floor)
        return bool(abs(self._offset[0]) > max(limit, noise[0])
                    or abs(self._offset[4]) > max(limit, noise[4]))  # fmt: skip

    def reference(self, t: float, V_ref: float, h_ref: float) -> tuple:
        """The plan's state and inputs at the sample ``t``, the plan and its gains (re-planned
        when a re-plan is due) and the schedule the feedback flies there."""
        n = self.nominal
        block_s = n.per * n.step_s
        position = (t - n.t0_s) / n.step_s
        if position < -1e-6:
            return (*self._trim_reference(n.schedule.start, V_ref, h_ref), self._plan,
                    self._gains)  # fmt: skip
        k = round(position)
        if abs(position - k) > 1e-6 or k >= n.blocks * n.per:
            if t >= n.end_s - 1e-9 * block_s:
                return (*self._trim_reference(n.schedule.end, V_ref, h_ref), self._plan,
                        self._gains)  # fmt: skip
            raise InputError(
                f"the preview mode samples at the plan's steps of {n.step_s:g} s from "
                f"{n.t0_s:g} s; t = {t!r} s is between two"
            )
        block, i = divmod(k, n.per)
        plan, gains = self._plan, self._gains
        if i == 0 and self._due(plan, block):
            try:
                plan, gains = self._replan(block, V_ref, h_ref)
            except ComputationError as exc:
                if plan is None:
                    raise
                self._failed = {"t_s": t, "error": str(exc)}  # recorded when committed
        states, inputs, nodes, cache = self._flown(plan, gains)
        at = k - plan.first * n.per
        return (states[at], inputs[block - plan.first],
                self._node_schedule(gains, nodes[at], cache), plan, gains)  # fmt: skip

    # The sample --------------------------------------------------------------------------------
    def _morph(self, t: float) -> MorphingState:
        """The commanded shape and its rates at a sample time ``t`` already checked (the
        schedule's call without its check of ``t``)."""
        s = self.nominal.schedule
        return MorphingState(*morph_at(FLOAT, t, s.start_s, s.duration_s, *s.start, *s.end,
                                       s.profile))  # fmt: skip

    def evaluate(self, t: float, dt: float, y, sweep_ratio: float, span_ratio: float,
                 V_ref: float | None = None, h_ref: float | None = None) -> Sample:  # fmt: skip
        """One sample (:meth:`ControlLaw.evaluate`), the law's state left unchanged."""
        d = self.feedback.data
        V_ref = d.V0_mps if V_ref is None else float(V_ref)
        h_ref = d.h0_m if h_ref is None else float(h_ref)
        y = [float(v) for v in y]
        saved = self.estimator.snapshot()
        before = (None, None, dt)  # the step just flown: command, shape at its start, length
        if self._last is not None:  # learn from it
            t0, y0, u0 = self._last
            before = (u0, self._morph(t0), t - t0)
            self.estimator.update(y0, *before, y)
        elif t < self.nominal.t0_s:  # the first sample, in the level flight before the morph
            self.estimator.start_trimmed(y, self.nominal.schedule(t), dt)
        learnt = self.estimator.snapshot()
        filter_saved = self.filter.snapshot()
        x = self.filter.update(y, *before, self.estimator)
        if type(x) is not list:  # filtered: an array
            x = x.tolist()
        filtered = self.filter.snapshot()
        self.filter.restore(filter_saved)
        plan_before, self._failed = self._plan, None
        x_ref, u_ref, sched, plan, gains = self.reference(t, V_ref, h_ref)
        self.estimator.restore(saved)
        sample = self.feedback.evaluate(t, dt, x, sweep_ratio, span_ratio, V_ref, h_ref,
                                        reference=(x_ref, u_ref), scheduled=sched)  # fmt: skip
        u = (float(sample.elevator_rad), float(sample.throttle_pct))
        a = -math.expm1(-dt / self.offset_time_s)
        offset = [o + a * (v - r - o) for o, v, r in zip(self._offset, x, x_ref, strict=True)]
        state = {"feedback": sample.state, "estimator": learnt, "plan": plan, "gains": gains,
                 "last": (t, y, u), "new_plan": plan is not plan_before,
                 "weights": learnt["weights"], "offset": offset, "filter": filtered,
                 "failed": self._failed}  # fmt: skip
        sample.diagnostics["plant_weights"] = tuple(learnt["weights"])
        sample.diagnostics["plan_s"] = plan.s if plan is not None else math.nan
        return Sample(sample.elevator_rad, sample.throttle_pct, sample.diagnostics, state)

    def commit(self, sample: Sample) -> None:
        st = sample.state
        self.feedback.commit(Sample(None, None, {}, st["feedback"]))
        self.estimator.restore(st["estimator"])
        self.filter.restore(st["filter"])
        if st["new_plan"]:
            p = st["plan"]
            self._plan_weights = np.array(st["weights"], float)
            self.replans.append({"t_s": st["last"][0], "s": p.s, "programs": p.programs,
                                 "wall_time_s": p.wall_time_s})  # fmt: skip
        if st["failed"] is not None:  # a re-plan that failed: the plan before flies on
            self.replans.append(st["failed"])
        self._plan, self._gains, self._last = st["plan"], st["gains"], st["last"]
        self._offset = st["offset"]

    def step(self, t, dt, y, sweep_ratio, span_ratio, V_ref=None, h_ref=None):
        sample = self.evaluate(t, dt, y, sweep_ratio, span_ratio, V_ref, h_ref)
        self.commit(sample)
        return sample
