"""The batch engine: a sweep's samples as vectorized lanes of the FMUs' own kernels.

A chunk of samples of one controller (and one set of gains) runs as lanes of one loop that
replays the co-simulation the FMU engine runs, step for step:

* the schedule: :func:`morphsim.control.schedule.morph_at` on lane arrays, at the times the
  schedule FMU keeps (``t_k + h``, as it adds the step to its own clock);
* the controller: the law on lanes (:meth:`~morphsim.control.laws.ControlLaw.reset` with
  ``lanes``), fed the aircraft's outputs through the same unit conversions as the FMUs
  (degrees out, radians in), sampled and committed as the controller FMU does;
* the aircraft: :func:`morphsim.aircraft.stepper.rk4_held` on lane arrays with the shape terms
  of each lane's morph and perturbation, from each lane's own trim; or, for a sweep on the LPV
  plant, :class:`morphsim.aircraft.lpv_plant.LPVStepper`'s RK4 on lanes (:class:`_LPVLanes`):
  A(p), B(p), the trim and each lane's Delta A, Delta B and forcing of eq. (72) interpolated at
  the stage shapes, from each lane's own equilibrium.

The kernels are the ones the FMUs run on floats (:mod:`morphsim.numerics`), so a lane differs
from its FMU run only by the rounding of numpy's elementwise functions against ``math``'s
(tests/test_kernels.py: 1e-12 per step). A lane that fails (its state leaves the model's domain,
its law cannot invert E B) fails alone, with the status and error the FMU engine gives, and the
metrics and the departure check are the FMU engine's (:func:`morphsim.runner.measure`).

This module runs inside sweep workers; :mod:`morphsim.sweep.runner` submits its chunks.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from morphsim.aircraft.dynamics import MorphingState, Perturbation, shape_terms
from morphsim.aircraft.lpv_plant import (
    ROW_A,
    ROW_B,
    ROW_FORCING,
    ROW_TRIM,
    LPVPlantData,
    LPVStepper,
    perturbation_weights,
)
from morphsim.aircraft.parameters import load_parameters
from morphsim.aircraft.stepper import (
    AircraftStepper,
    rk4,
    rk4_held,
    shape_ahead,
    state_fault,
    state_ok,
)
from morphsim.aircraft.trim import H0_M, V0_MPS
from morphsim.analysis.metrics import departure
from morphsim.control.registry import law_spec
from morphsim.control.schedule import morph_at
from morphsim.errors import InputError
from morphsim.numerics import ARRAY
from morphsim.records import value_equality
from morphsim.runner import MEASURED_COLUMNS, measure
from morphsim.scenario import Run
from morphsim.util import DEG, interpolate_table

__all__ = ["CHUNK_LANES", "LaneTable", "run_chunk"]

#: Lanes per chunk: numpy's per-call overhead is spread over this many runs (4.5 us per lane
#: and step at 256 lanes, 3.3 at 512: bench/sweep_throughput.py), while the chunks of a large
#: sweep still spread over the workers.
CHUNK_LANES = 512
#: The aircraft FMU's default largest RK4 sub-step, s: the batch engine takes one per step.
_MAX_SUBSTEP_S = 0.002
_PERTURBATIONS = ("delta_CL", "delta_CD", "delta_CM", "delta_Q", "delta_mass")


@value_equality
@dataclass(frozen=True)
class _LanePerturbation:
    """Eq. (72)'s perturbations as lane arrays (the fields :class:`Perturbation` has)."""

    CL: np.ndarray
    CD: np.ndarray
    CM: np.ndarray
    Q: np.ndarray
    mass: np.ndarray


class LaneTable:
    """One lane's recorded outputs, as :func:`morphsim.runner.measure` reads a run."""

    def __init__(self, times: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        self.times, self._columns = times, columns

    def column(self, name: str) -> np.ndarray:
        return self._columns[name]


def _times(stop_time_s: float, step_s: float) -> tuple[np.ndarray, np.ndarray, int]:
    """The master's communication points, the FMUs' own clocks at them, and the step count.

    As :func:`morphsim.cosim.execution.simulate`: ``t_k = k h``, the last step shorter if the
    stop time is not a multiple; an FMU's clock is the previous point plus the step it took.
    """
    n = math.ceil(stop_time_s / step_s - 1e-9)
    master = np.empty(n + 1)
    clocks = np.empty(n + 1)
    master[0] = clocks[0] = t = 0.0
    for k in range(n):
        dt = min(step_s, stop_time_s - t)
        clocks[k + 1] = t + dt
        t = (k + 1) * step_s if k + 1 < n else t + dt
        master[k + 1] = t
    return master, clocks, n


def _law(controller: str, data, parameters: list[dict], step_s: float):
    """The chunk's law on lanes; every lane must share its gains and limits."""
    spec = law_spec(controller)
    configs = {tuple(sorted(p["controller"].items())) for p in parameters}
    if len(configs) != 1:
        raise InputError("a batch chunk's lanes must share the controller's parameters")
    ctl = dict(parameters[0]["controller"])
    period = ctl.pop("sample_period_s", step_s)
    if abs(period - step_s) > 1e-12 * step_s:
        raise InputError(
            f"the batch engine samples the controller every step: sample_period_s = {period!r} "
            f"s must equal the step {step_s!r} s"
        )
    limits = {
        "elevator_limits_rad": (
            ctl.pop("elevator_min_deg", data.elevator_limits_rad[0] / DEG) * DEG,
            ctl.pop("elevator_max_deg", data.elevator_limits_rad[1] / DEG) * DEG,
        ),
        "throttle_limits_pct": (
            ctl.pop("throttle_min_pct", data.throttle_limits_pct[0]),
            ctl.pop("throttle_max_pct", data.throttle_limits_pct[1]),
        ),
    }
    F = [ctl.pop(f"F{i}{j}", None) for i in (1, 2) for j in (1, 2)]
    if any(v is not None for v in F):
        limits["F"] = np.array(
            [v if v is not None else data.F[k // 2, k % 2] for k, v in enumerate(F)]
        ).reshape(2, 2)
    unknown = set(ctl) - set(spec.gain_names)
    if unknown:
        raise InputError(f"controller parameters {sorted(unknown)} are not gains of {controller}")
    law = spec.build(replace(data, **limits), {**spec.defaults, **ctl})
    law.reset(lanes=len(parameters))
    return law


def _initial_states(params, parameters: list[dict]):
    """Each lane's trim at its initial shape, as the aircraft FMU starts, and the lanes that
    have none (they go to the FMU engine, for its error)."""
    states, trims, untrimmed = [], [], set()
    for lane, p in enumerate(parameters):
        a = p["aircraft"]
        _substep_check(a)
        try:
            perturbation = Perturbation(*(a.get(k, 0.0) for k in _PERTURBATIONS))
            _, point = AircraftStepper.trimmed(
                params,
                a.get("initial_sweep_ratio", 0.0),
                a.get("initial_span_ratio", 0.8),
                a.get("trim_V_mps", V0_MPS),
                a.get("trim_h_m", H0_M),
                perturbation,
            )
        except ValueError:  # no trim, or parameters the FMU refuses: the FMU engine's error
            untrimmed.add(lane)
            continue
        states.append(point.state)
        trims.append(perturbation)
    if not states:
        return None, None, untrimmed
    for lane in sorted(untrimmed):  # a stand-in lane, masked from the start
        states.insert(lane, states[0])
        trims.insert(lane, trims[0])
    x = [np.array(v, dtype=float) for v in zip(*states, strict=True)]
    lanes = _LanePerturbation(
        *(np.array([getattr(p, f) for p in trims]) for f in ("CL", "CD", "CM", "Q", "mass"))
    )
    return x, lanes, untrimmed


def _substep_check(a: dict) -> None:
    if a.get("max_substep_s", _MAX_SUBSTEP_S) != _MAX_SUBSTEP_S:
        raise InputError("the batch engine runs the aircraft's default max_substep_s only")


class _NonlinearLanes:
    """The nonlinear aircraft on lanes: the FMU's kernel, with each lane's shape terms held
    over the step (the terms are made again only when the lanes' shapes move)."""

    def __init__(self, params, parameters: list[dict]) -> None:
        self.params = params
        self.x, self._perturbation, self.untrimmed = _initial_states(params, parameters)
        self._key, self._terms = None, None

    def step(self, x: list, dt: float, elevator, throttle, morph: tuple) -> list:
        key = tuple(v.tobytes() for v in morph)
        if key != self._key:  # level flight before and after a morph: the same terms
            self._terms = shape_terms(self.params, MorphingState(*morph), self._perturbation,
                                      ns=ARRAY)  # fmt: skip
            self._key = key
        return rk4_held(ARRAY, self._terms, x, dt, elevator, throttle)


class _LPVLanes:
    """The LPV plant on lanes, as :class:`~morphsim.aircraft.lpv_plant.LPVStepper` flies it:
    RK4 sub-steps with the controls held and the shape extrapolated to the stage times, each
    lane from its own equilibrium. A lane's model is the nominal node table plus its weights
    (:func:`~morphsim.aircraft.lpv_plant.perturbation_weights`) times the perturbation parts,
    both interpolated at the lane's shape: the FMU weights the node tables first, so the two
    differ by rounding (the interpolation is linear)."""

    def __init__(self, data: LPVPlantData, parameters: list[dict]) -> None:
        self.data = data
        starts, weights, self.untrimmed = [], [], set()
        for lane, p in enumerate(parameters):
            a = p["aircraft"]
            _substep_check(a)
            try:
                perturbation = Perturbation(*(a.get(k, 0.0) for k in _PERTURBATIONS))
                _, start = LPVStepper.trimmed(data.perturbed(perturbation),
                                              a.get("initial_sweep_ratio", 0.0),
                                              a.get("initial_span_ratio", 0.8))  # fmt: skip
            except ValueError:  # no equilibrium, no parts, a bad shape: the FMU engine's error
                self.untrimmed.add(lane)
                continue
            starts.append(start.x)
            weights.append(perturbation_weights(perturbation))
        self.x = None
        if starts:
            for lane in sorted(self.untrimmed):  # a stand-in lane, masked from the start
                starts.insert(lane, starts[0])
                weights.insert(lane, weights[0])
            self.x = [np.array(v, dtype=float) for v in zip(*starts, strict=True)]
        self._weights = np.array(weights)  # (lanes, 4)
        self._perturbed = bool(np.any(self._weights))
        if self._perturbed:
            n1, n2 = data.sweep_grid.size, data.span_grid.size
            # Each part's A, B and f: a node-table row without the trims (f from ROW_B.stop).
            self._parts = np.concatenate([data.A_parts.reshape(n1, n2, 4, 25),
                                          data.B_parts.reshape(n1, n2, 4, 10),
                                          data.f_parts], axis=-1)  # fmt: skip
        self._points: dict = {}

    def _point(self, lam: np.ndarray, xi: np.ndarray) -> tuple:
        """A (lanes, 25), B (lanes, 10), the trim (lanes, 4) and the forcing (lanes, 5)."""
        key = lam.tobytes() + xi.tobytes()
        point = self._points.get(key)
        if point is not None:
            return point
        d, n = self.data, lam.size
        one = lam.min() == lam.max() and xi.min() == xi.max()  # a sweep without manoeuvres
        at = (lam[:1], xi[:1]) if one else (lam, xi)
        row = interpolate_table(d.sweep_grid, d.span_grid, d.node_table, *at)
        if one:
            row = np.broadcast_to(row, (n, row.shape[1]))
        A, B, trim, forcing = row[:, ROW_A], row[:, ROW_B], row[:, ROW_TRIM], row[:, ROW_FORCING]
        if self._perturbed:
            parts = interpolate_table(d.sweep_grid, d.span_grid, self._parts, *at)
            extra = (self._weights @ parts[0] if one
                     else np.einsum("lk,lkc->lc", self._weights, parts))  # fmt: skip
            A, B = A + extra[:, ROW_A], B + extra[:, ROW_B]
            forcing = forcing + extra[:, ROW_B.stop :]
        if len(self._points) > 8:  # the stage shapes of one step, and the last step's
            self._points.clear()
        point = self._points[key] = (A, B, trim, forcing)
        return point

    def _rate(self, tau: float, x: list, stages: dict, elevator, throttle) -> list:
        m = stages[tau]
        A, B, trim, forcing = self._point(m[0], m[1])
        dx = np.stack((x[0] - self.data.V0_mps, x[1] - trim[:, 0], x[2], x[3] - trim[:, 1],
                       x[4] - self.data.h0_m))  # fmt: skip
        # Each row summed left to right, as LPVPoint.derivative sums it: the A terms, then B, d.
        terms = A.T.reshape(5, 5, -1) * dx  # [row, column, lane]
        rows = terms[:, 0] + terms[:, 1] + terms[:, 2] + terms[:, 3] + terms[:, 4]
        Bt = B.T.reshape(5, 2, -1)
        rows = rows + Bt[:, 0] * (elevator - trim[:, 2]) + Bt[:, 1] * (throttle - trim[:, 3])
        return list(rows + forcing.T)

    def step(self, x: list, dt: float, elevator, throttle, morph: tuple) -> list:
        n = max(1, math.ceil(dt / _MAX_SUBSTEP_S - 1e-9))
        h = dt / n
        for k in range(n):
            m = morph if k == 0 else shape_ahead(ARRAY, morph, k * h)
            # The shapes at rk4's stage times (0, h/2, h), each extrapolated once.
            stages = {0.0: m, 0.5 * h: shape_ahead(ARRAY, m, 0.5 * h), h: shape_ahead(ARRAY, m, h)}
            x = rk4(self._rate, 0.0, x, h, stages, elevator, throttle)
        return x


def _schedules(parameters: list[dict]) -> tuple[dict, str]:
    keys = ("start_time_s", "duration_s", "from_sweep_ratio", "from_span_ratio",
            "to_sweep_ratio", "to_span_ratio")  # fmt: skip
    defaults = (10.0, 10.0, 0.0, 0.8, 1.0, 0.0)
    arrays = {k: np.array([p["schedule"].get(k, d) for p in parameters], dtype=float)
              for k, d in zip(keys, defaults, strict=True)}  # fmt: skip
    profiles = {p["schedule"].get("profile", "quintic") for p in parameters}
    if len(profiles) != 1:
        raise InputError("a batch chunk's lanes must share the schedule's profile")
    return arrays, profiles.pop()


def _fmu_error(t: float, component: str, message: str) -> str:
    """A lane's error, worded as the FMU engine's: the master's discarded step, the FMU's log."""
    return (
        f"at t = {t:g} s: FMICallException: fmi2DoStep failed with status 2 (discard). "
        f"(logged: {component}: {message})"
    )


def run_chunk(
    controller: str,
    samples: list[dict],
    parameters: list[dict],
    data,
    stop_time_s: float,
    step_s: float,
    fallback: Callable[[dict, dict], dict] | None = None,
    lpv: LPVPlantData | None = None,
) -> list[dict]:
    """Run ``samples`` (with their FMU parameters) as lanes; one record per sample, in order.

    The lanes fly the nonlinear aircraft, or with ``lpv`` (the plant the LPV FMU carries) the
    LPV plant.

    Each record is the FMU engine's: ``{"status", "error", "metrics", "wall_time_s",
    "worker"}``; ``data`` is the controller design the controller FMU carries. A lane that
    fails for a reason other than its state leaving the model's domain (no initial trim, an
    ill-conditioned law) is run again by ``fallback(sample, parameters)``, the FMU engine, so
    that its error is the FMU engine's own; without a fallback it fails with the batch
    engine's message.
    """
    wall = time.perf_counter()
    n_lanes = len(samples)
    params = load_parameters()
    law = _law(controller, data, parameters, step_s)
    plant = _NonlinearLanes(params, parameters) if lpv is None else _LPVLanes(lpv, parameters)
    x, untrimmed = plant.x, plant.untrimmed
    if x is None:  # no lane has a trim
        return [_delegated(fallback, s, p, "the aircraft has no initial trim")
                for s, p in zip(samples, parameters, strict=True)]  # fmt: skip
    sched, profile = _schedules(parameters)
    master, clocks, n = _times(stop_time_s, step_s)
    # Lanes first: each lane's history is contiguous for its metrics (columns strided over the
    # lanes cost 5x in measure), and a step's writes stay within a few cache lines per lane.
    record = {name: np.empty((n_lanes, n + 1)) for name in MEASURED_COLUMNS}
    error: list[str | None] = [None] * n_lanes
    alive = np.ones(n_lanes, bool)
    delegated = set(untrimmed)
    alive[list(untrimmed)] = False
    with np.errstate(all="ignore"):  # failed lanes are masked, not warned about
        for k in range(n + 1):
            t, clock = float(master[k]), float(clocks[k])
            morph = morph_at(ARRAY, clock, sched["start_time_s"], sched["duration_s"],
                             sched["from_sweep_ratio"], sched["from_span_ratio"],
                             sched["to_sweep_ratio"], sched["to_span_ratio"], profile)  # fmt: skip
            outputs = (x[0], x[1] * (1 / DEG), x[2] * (1 / DEG), x[3] * (1 / DEG), x[4])
            y = (outputs[0], outputs[1] * DEG, outputs[2] * DEG, outputs[3] * DEG, outputs[4])
            sample = law.evaluate(clock, step_s, y, morph[0], morph[1])
            elevator_deg, throttle = sample.elevator_rad / DEG, sample.throttle_pct
            for name, value in zip(MEASURED_COLUMNS, (*outputs, elevator_deg, throttle, morph[0],
                                               morph[1]), strict=True):  # fmt: skip
                record[name][:, k] = value
            for lane, why in law.faults.items():
                if alive[lane]:
                    alive[lane] = False
                    delegated.add(lane)
                    error[lane] = f"at t = {t:g} s: the controller failed: {why}"
            if k == n or not alive.any():
                break
            dt = float(master[k + 1] - master[k]) if k + 1 < n else float(clocks[k + 1] - t)
            elevator = elevator_deg * DEG
            # The aircraft FMU's range check of its input (the controller's limits may be wider).
            bad = ~((elevator_deg >= params.elevator_min_deg) &
                    (elevator_deg <= params.elevator_max_deg))  # fmt: skip
            for lane in np.flatnonzero(bad & alive):
                alive[lane] = False
                error[lane] = _fmu_error(t, "aircraft", f"rejected elevator_deg = "
                                         f"{float(elevator_deg[lane])!r} is outside "
                                         f"[{params.elevator_min_deg:g}, "
                                         f"{params.elevator_max_deg:g}]")  # fmt: skip
            new = plant.step(x, dt, elevator, throttle, morph)
            ok = state_ok(new) & alive
            for lane in np.flatnonzero(alive & ~ok):
                lane_state = [float(v[lane]) for v in new]
                alive[lane] = False
                error[lane] = _fmu_error(t, "aircraft", f"doStep at t = {t:g} s failed: the step "
                                         f"from t = {t:g} s gave the state {np.array(lane_state)}"
                                         f": {state_fault(lane_state)}")  # fmt: skip
            x = [np.where(ok, a, b) for a, b in zip(new, x, strict=True)]
            law.commit(sample)
    share = (time.perf_counter() - wall) / n_lanes
    trims: dict[bytes, np.ndarray] = {}  # the trims along each distinct recorded morph
    out = []
    for lane, s in enumerate(samples):
        if lane in delegated:
            out.append(_delegated(fallback, s, parameters[lane], error[lane] or
                                  "the aircraft has no initial trim"))  # fmt: skip
            continue
        rec = {"status": "failed", "error": error[lane], "metrics": None, "worker": os.getpid(),
               "wall_time_s": share}  # fmt: skip
        if error[lane] is None:
            run = Run(s["id"], controller, s["id"], parameters[lane])
            table = LaneTable(master, {name: a[lane] for name, a in record.items()})
            shapes = np.stack([table.column("schedule.sweep_ratio"),
                               table.column("schedule.span_ratio")])  # fmt: skip
            key = hashlib.sha1(shapes.tobytes()).digest()
            try:
                if key not in trims:
                    trims[key] = data.trims(shapes[0], shapes[1])
                rec["metrics"] = measure(table, run, data, trims=trims[key])
            except Exception as exc:
                rec.update(error=f"{type(exc).__name__}: {exc}")
            else:
                departed = departure(rec["metrics"])
                rec.update(status="failed" if departed else "ok", error=departed)
        out.append(rec)
    return out


def _delegated(fallback, sample: dict, parameters: dict, why: str) -> dict:
    """The FMU engine's record of a lane the batch engine does not finish, or a failure."""
    if fallback is not None:
        return fallback(sample, parameters)
    return {"status": "failed", "error": why, "metrics": None, "worker": os.getpid(),
            "wall_time_s": 0.0}  # fmt: skip
