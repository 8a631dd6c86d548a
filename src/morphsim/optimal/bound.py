"""The physical limit of a morph: the minimax optimal control through it, on the FMU's plant.

Pinned problem (one run of a scenario):

* the window runs from the morph's start to ``settle_s`` (10 s) after its end, or to the stop
  time if that comes first; before and after it the inputs are the trims;
* the run starts at the perturbed plant's trim at the initial shape, and at the window's end
  the state must be the perturbed trim at the final shape, so the run settles;
* the inputs are held for ``hold_s`` (0.1 s) within the actuator limits, and the plant is the
  one the aircraft FMU steps (:mod:`morphsim.optimal.transcription`: the same kernel, RK4
  sub-steps and schedule sampling at every communication step);
* ``s`` bounds ``|V - V_ref|`` (m/s) and ``|h - h_ref|`` (m) at every communication point, and
  the problem minimises ``s``.

It is solved by multiple shooting (a state node at every input change) with IPOPT. The result
is the best value *found*: a local optimum over held inputs, so an upper estimate of the true
limit, not a lower bound on it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from morphsim.aircraft.dynamics import NOMINAL, Perturbation
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.trim import H0_M, V0_MPS, operating_point
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import ComputationError, InputError
from morphsim.optimal.transcription import N_TERMS, plant_terms, substep_function
from morphsim.records import value_equality

__all__ = ["CONVERGED", "BoundProblem", "BoundResult", "solve_bound"]

#: IPOPT's return statuses that count as converged at the stated tolerances.
CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class BoundProblem:
    """One run's minimax problem (SI units; see the module docstring for what is pinned)."""

    params: AircraftParameters
    schedule: MorphingSchedule
    perturbation: Perturbation = NOMINAL
    stop_time_s: float = 40.0
    step_s: float = 0.002  # the communication step the FMU is stepped at
    max_substep_s: float = 0.002  # the FMU's largest RK4 step
    hold_s: float = 0.1  # inputs held this long
    settle_s: float = 10.0  # the window ends this long after the morph
    V_ref_mps: float = V0_MPS
    h_ref_m: float = H0_M

    def window(self) -> tuple[float, float]:
        """``(start, end)`` of the window, s: the morph's start to ``settle_s`` after its end,
        or to the stop time if that comes first."""
        start = self.schedule.start_s
        end = min(start + self.schedule.duration_s + self.settle_s, self.stop_time_s)
        if not end > start:
            raise InputError(
                f"the window [{start:g}, {end:g}] s is empty: the stop time "
                f"{self.stop_time_s:g} s must come after the morph's start {start:g} s"
            )
        return start, end

    def intervals(self) -> tuple[int, int]:
        """``(K, per)``: the window's input intervals and the communication steps in each."""
        start, end = self.window()
        per = round(self.hold_s / self.step_s)
        if per < 1 or not math.isclose(per * self.step_s, self.hold_s, rel_tol=1e-9):
            raise InputError(
                f"hold_s = {self.hold_s!r} s must be a whole number of steps of {self.step_s!r} s"
            )
        K = math.ceil((end - start) / self.hold_s - 1e-9)
        return K, per


@value_equality
@dataclass(frozen=True)
class BoundResult:
    """The solution of a :class:`BoundProblem`.

    ``t`` (s) are the communication points of the window, ``x`` the states there (rows
    ``[V, alpha, q, theta, h]``), ``u`` the inputs held over each step (rows ``[elevator (rad),
    throttle (%)]``), ``s`` the bound (m/s and m; None unless converged).
    """

    s: float | None
    status: str
    converged: bool
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    iterations: int
    wall_time_s: float


def _guess(opti, X, U, s, start, end, K: int) -> None:
    """The trims blended linearly across the window: a feasible-looking start."""
    x0, xf = np.array(start.state), np.array(end.state)
    u0 = np.array([start.elevator_rad, start.throttle_pct])
    uf = np.array([end.elevator_rad, end.throttle_pct])
    for k in range(K + 1):
        a = k / K
        opti.set_initial(X[:, k], (1 - a) * x0 + a * xf)
        if k < K:
            opti.set_initial(U[:, k], (1 - a) * u0 + a * uf)
    opti.set_initial(s, 1.0)


def solve_bound(
    problem: BoundProblem,
    tol: float = 1e-10,
    constraint_tol: float = 1e-9,
    max_iter: int = 1500,
) -> BoundResult:
    """Solve ``problem`` with IPOPT; a run that does not converge has ``s = None``.

    ``tol`` is IPOPT's overall tolerance and ``constraint_tol`` its constraint violation
    tolerance (m/s and m here).

    Raises :class:`ComputationError` where the shape has no operating point to start or end
    at, :class:`InputError` for a bad problem.
    """
    p, pert = problem.params, problem.perturbation
    t0, _ = problem.window()
    K, per = problem.intervals()
    n_steps = K * per
    W, dt, sub = plant_terms(  # sub: RK4 sub-steps per communication step
        p, problem.schedule, t0, problem.step_s, n_steps, pert, problem.max_substep_s
    )
    start = operating_point(p, *problem.schedule.start, perturbation=pert)
    end = operating_point(p, *problem.schedule.end, perturbation=pert)
    if not (start.converged and end.converged):
        raise ComputationError("the perturbed plant has no level-flight trim at the morph's ends")
    step = substep_function(dt).mapaccum("interval", per * sub)
    x, u, w = ca.MX.sym("x", 5), ca.MX.sym("u", 2), ca.MX.sym("w", N_TERMS, per * sub)
    interval = ca.Function("interval", [x, u, w], [step(x, ca.repmat(u, 1, per * sub), w)])
    opti = ca.Opti()
    X, U, s = opti.variable(5, K + 1), opti.variable(2, K), opti.variable()
    states = interval.map(K, "serial")(X[:, :K], U, ca.DM(W))[:, sub - 1 :: sub]
    opti.subject_to(X[:, 0] == np.array(start.state))
    opti.subject_to(states[:, per - 1 :: per] == X[:, 1:])
    opti.subject_to(opti.bounded(-s, states[0, :] - problem.V_ref_mps, s))
    opti.subject_to(opti.bounded(-s, states[4, :] - problem.h_ref_m, s))
    elevator = (math.radians(p.elevator_min_deg), math.radians(p.elevator_max_deg))
    opti.subject_to(opti.bounded(elevator[0], U[0, :], elevator[1]))
    opti.subject_to(opti.bounded(p.throttle_min_pct, U[1, :], p.throttle_max_pct))
    opti.subject_to(X[:, K] == np.array(end.state))
    opti.minimize(s)
    _guess(opti, X, U, s, start, end, K)
    # The constraints are on m/s and m, and s itself may be 1e-4: IPOPT's default violation
    # tolerance (1e-4) would be the size of the answer.
    options = {
        "tol": tol,
        "constr_viol_tol": constraint_tol,
        "max_iter": max_iter,
        "print_level": 0,
        "sb": "yes",
    }
    opti.solver("ipopt", {"print_time": False}, options)
    wall = time.perf_counter()
    try:
        sol = opti.solve()
        value = sol.value
    except RuntimeError:  # not converged: the last iterate, reported as such
        value = opti.debug.value
    stats = opti.stats()
    status = str(stats["return_status"])
    converged = status in CONVERGED
    times = t0 + problem.step_s * np.arange(n_steps + 1)
    x_all = np.column_stack([value(X[:, 0]), value(states)]).T
    u_held = np.repeat(np.atleast_2d(value(U)).reshape(2, K), per, axis=1).T
    return BoundResult(
        float(value(s)) if converged else None,
        status,
        converged,
        times,
        x_all,
        u_held,
        int(stats["iter_count"]),
        time.perf_counter() - wall,
    )
