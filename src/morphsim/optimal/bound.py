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

It is solved by multiple shooting (a state node at every input change) with IPOPT, from more
than one starting guess (:func:`guesses`). The result is the best value *found*: a local
optimum over held inputs, so an upper estimate of the true limit, not a lower bound on it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from morphsim.aircraft.dynamics import NOMINAL, Perturbation
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.trim import H0_M, V0_MPS, TrimPoint, operating_point
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import ComputationError, InputError
from morphsim.optimal.transcription import N_TERMS, plant_terms, substep_function
from morphsim.records import value_equality

__all__ = [
    "CONVERGED",
    "BoundProblem",
    "BoundResult",
    "Guess",
    "Tolerances",
    "blend_guess",
    "coarse",
    "guesses",
    "input_limits",
    "path_trim_guess",
    "resampled_guess",
    "solve_bound",
]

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

    def ends(self) -> tuple[TrimPoint, TrimPoint]:
        """The perturbed plant's trims at the morph's first and last shape.

        Raises :class:`ComputationError` where either has no trim within the limits."""
        pert = self.perturbation
        start = operating_point(self.params, *self.schedule.start, perturbation=pert)
        end = operating_point(self.params, *self.schedule.end, perturbation=pert)
        for name, point in (("first", start), ("last", end)):
            if not point.converged:
                raise ComputationError(
                    f"the plant {pert} has no level-flight trim within the actuator limits at "
                    f"the morph's {name} shape ({point.sweep_ratio:g}, {point.span_ratio:g})"
                )
        return start, end


@dataclass(frozen=True)
class Tolerances:
    """IPOPT's tolerances.

    ``constraint`` (m/s and m) is the largest violation of a state or deviation constraint;
    ``relative`` scales it to the bound: a solve whose guess of ``s`` is ``s0`` uses
    ``min(constraint, relative * s0)``, so that a bound of 1e-4 m is not decided by a
    violation of 1e-6 m. ``optimality`` is IPOPT's ``tol``. A solve also ends, as
    Solved_To_Acceptable_Level, once for 15 iterations in a row the constraints hold to 10x
    their tolerance, the scaled optimality error is below ``acceptable`` and ``s`` changes
    by less than ``objective_change`` (relative): converged in ``s`` to that many digits,
    though the multipliers are not (IPOPT's default would accept violations of 1e-2 m/s
    and m, bigger than the nominal bound)."""

    optimality: float = 1e-10
    constraint: float = 1e-9
    relative: float = 1e-5
    acceptable: float = 1e-6
    objective_change: float = 1e-7
    max_iter: int = 1500

    def ipopt(self, s_guess: float) -> dict:
        viol = min(self.constraint, self.relative * max(s_guess, 1e-12))
        return {
            "tol": self.optimality,
            "constr_viol_tol": viol,
            "acceptable_tol": self.acceptable,
            "acceptable_constr_viol_tol": 10 * viol,
            "acceptable_obj_change_tol": self.objective_change,
            "max_iter": self.max_iter,
            "print_level": 0,
            "sb": "yes",
        }


@value_equality
@dataclass(frozen=True)
class Guess:
    """A starting point: the states at the K + 1 nodes (5, K + 1), the inputs of the K
    intervals (2, K: elevator rad, throttle %) and ``s``."""

    name: str
    X: np.ndarray
    U: np.ndarray
    s: float
    #: The multipliers of a solved problem, by constraint group (:data:`_GROUPS`), and the
    #: times (s) of its deviation constraints: a warm start for the same problem on another
    #: plant step (:func:`solve_bound` maps them by time).
    duals: dict[str, np.ndarray] | None = None
    path_times_s: np.ndarray | None = None


@value_equality
@dataclass(frozen=True)
class BoundResult:
    """The solution of a :class:`BoundProblem`.

    ``t`` (s) are the communication points of the window, ``x`` the states there (rows
    ``[V, alpha, q, theta, h]``), ``u`` the inputs held over each step (rows ``[elevator (rad),
    throttle (%)]``), ``s`` the bound (m/s and m; None unless converged). ``guess`` names the
    starting point it came from; ``nodes`` is the solution as a :class:`Guess` (to warm-start
    another solve from).
    """

    s: float | None
    status: str
    converged: bool
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    iterations: int
    wall_time_s: float
    guess: str = ""
    nodes: Guess | None = None


def _trim_vectors(point: TrimPoint) -> tuple[np.ndarray, np.ndarray]:
    return np.array(point.state), np.array([point.elevator_rad, point.throttle_pct])


def input_limits(params: AircraftParameters) -> tuple[np.ndarray, np.ndarray]:
    """The inputs' lower and upper limits: ``[elevator (rad), throttle (%)]`` each."""
    low = [math.radians(params.elevator_min_deg), params.throttle_min_pct]
    high = [math.radians(params.elevator_max_deg), params.throttle_max_pct]
    return np.array(low), np.array(high)


#: IPOPT's warm start from a solution's primal and dual values: a small barrier, and the
#: iterate left where it is rather than pushed into the interior.
_WARM = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-7,
    "warm_start_bound_push": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}
_PATH = ("V_high", "V_low", "h_high", "h_low")


def _mapped_duals(start: Guess, sizes: dict[str, int], path_times: np.ndarray) -> np.ndarray:
    """``start``'s multipliers laid onto a problem with the same nodes and other deviation
    points: each deviation constraint's multiplier goes to the point nearest its time (the
    sum of the multipliers, what the optimum is sensitive to, is kept)."""
    out = []
    for name, size in sizes.items():
        given = start.duals.get(name)
        if name in _PATH:
            lam = np.zeros(size)
            at = np.searchsorted(path_times, start.path_times_s - 1e-9)
            np.add.at(lam, np.clip(at, 0, size - 1), given)
            out.append(lam)
        elif given is not None and given.size == size:
            out.append(given)
        else:
            out.append(np.zeros(size))
    return np.concatenate(out)


def blend_guess(problem: BoundProblem) -> Guess:
    """The trims at the morph's ends, blended linearly across the window."""
    (x0, u0), (xf, uf) = (_trim_vectors(p) for p in problem.ends())
    K, _ = problem.intervals()
    a = np.linspace(0.0, 1.0, K + 1)
    X = np.outer(x0, 1 - a) + np.outer(xf, a)
    U = np.outer(u0, 1 - a[:-1]) + np.outer(uf, a[:-1])
    return Guess("blend", X, U, 1.0)


def path_trim_guess(problem: BoundProblem) -> Guess:
    """The trim of the shape the schedule gives at each node (where there is none within the
    limits, the elevator-saturated balance), the inputs clipped to the limits: the path a
    trim-scheduled law would follow."""
    start, end = problem.window()
    K, _ = problem.intervals()
    times = start + problem.hold_s * np.arange(K + 1)
    X, U = np.empty((5, K + 1)), np.empty((2, K + 1))
    for k, t in enumerate(times):
        m = problem.schedule(min(t, end))
        point = operating_point(
            problem.params, m.sweep_ratio, m.span_ratio, perturbation=problem.perturbation
        )
        X[:, k], U[:, k] = _trim_vectors(point)
    X[:, 0], X[:, K] = (_trim_vectors(p)[0] for p in problem.ends())
    low, high = input_limits(problem.params)
    return Guess("path_trim", X, np.clip(U[:, :K], low[:, None], high[:, None]), 1.0)


def resampled_guess(problem: BoundProblem, result: BoundResult) -> Guess:
    """A solution of the same window at the same communication step on another input grid,
    as a starting point for ``problem``: the states at its nodes, the inputs at its
    intervals' starts (exact where the grids nest, as when the hold is halved)."""
    K, per = problem.intervals()
    if len(result.t) != K * per + 1 or result.t[0] != problem.window()[0]:
        raise InputError(
            f"the solution has {len(result.t)} points from {result.t[0]:g} s; the problem "
            f"needs {K * per + 1} from {problem.window()[0]:g} s at the same step"
        )
    X = result.x[::per].T
    U = result.u[::per].T
    return Guess(f"{result.guess}, resampled", X, U, float(result.s or 1.0))


def guesses(problem: BoundProblem) -> list[Guess]:
    """The starting points :func:`morphsim.bounds.solve_run` tries: :func:`blend_guess`
    and :func:`path_trim_guess`."""
    return [blend_guess(problem), path_trim_guess(problem)]


def solve_bound(
    problem: BoundProblem,
    start: Guess | None = None,
    tolerances: Tolerances | None = None,
) -> BoundResult:
    """Solve ``problem`` with IPOPT from ``start`` (default :func:`blend_guess`); a run that
    does not converge has ``s = None``.

    Raises :class:`ComputationError` where the shape has no operating point to start or end
    at, :class:`InputError` for a bad problem or a guess of the wrong shape.
    """
    p, pert = problem.params, problem.perturbation
    t0, _ = problem.window()
    K, per = problem.intervals()
    first, last = problem.ends()
    start = start or blend_guess(problem)
    if start.X.shape != (5, K + 1) or start.U.shape != (2, K):
        raise InputError(
            f"guess {start.name!r} has nodes {start.X.shape} and inputs {start.U.shape}; the "
            f"problem has {(5, K + 1)} and {(2, K)}"
        )
    n_steps = K * per
    W, dt, sub = plant_terms(  # sub: RK4 sub-steps per communication step
        p, problem.schedule, t0, problem.step_s, n_steps, pert, problem.max_substep_s
    )
    n = per * sub
    step = substep_function(dt).mapaccum("interval", n)
    x, u, w = ca.MX.sym("x", 5), ca.MX.sym("u", 2), ca.MX.sym("w", N_TERMS, n)
    # Expanded to one SX expression per interval: about 2x faster to differentiate than the
    # mapaccum's MX graph, and small (26k instructions for 50 sub-steps).
    interval = ca.Function("interval", [x, u, w], [step(x, ca.repmat(u, 1, n), w)]).expand()
    opti = ca.Opti()
    X, U, s = opti.variable(5, K + 1), opti.variable(2, K), opti.variable()
    states = interval.map(K, "serial")(X[:, :K], U, ca.DM(W))[:, sub - 1 :: sub]
    low, high = input_limits(p)
    dV, dh = states[0, :] - problem.V_ref_mps, states[4, :] - problem.h_ref_m
    groups = {  # in the order of opti.g (_GROUPS)
        "start": X[:, 0] == _trim_vectors(first)[0],
        "continuity": states[:, per - 1 :: per] == X[:, 1:],
        "V_high": dV - s <= 0,
        "V_low": -dV - s <= 0,
        "h_high": dh - s <= 0,
        "h_low": -dh - s <= 0,
        "elevator": opti.bounded(low[0], U[0, :], high[0]),
        "throttle": opti.bounded(low[1], U[1, :], high[1]),
        "end": X[:, K] == _trim_vectors(last)[0],
    }
    sizes = {}
    for name, constraint in groups.items():
        before = opti.ng
        opti.subject_to(constraint)
        sizes[name] = opti.ng - before
    opti.minimize(s)
    opti.set_initial(X, start.X)
    opti.set_initial(U, start.U)
    opti.set_initial(s, start.s)
    path_times = t0 + problem.step_s * np.arange(1, n_steps + 1)
    options = (tolerances or Tolerances()).ipopt(start.s)
    if start.duals is not None:
        opti.set_initial(opti.lam_g, _mapped_duals(start, sizes, path_times))
        options.update(_WARM)
    opti.solver("ipopt", {"print_time": False}, options)
    wall = time.perf_counter()
    try:
        value = opti.solve().value
    except RuntimeError:  # not converged: the last iterate, reported as such
        value = opti.debug.value
    stats = opti.stats()
    status = str(stats["return_status"])
    converged = status in CONVERGED
    x_all = np.column_stack([value(X[:, 0]), value(states)]).T
    U_opt = np.atleast_2d(value(U)).reshape(2, K)
    lam = np.atleast_1d(np.asarray(value(opti.lam_g), float)).ravel()
    bounds = np.cumsum([0, *sizes.values()])
    duals = {n: lam[bounds[i] : bounds[i + 1]] for i, n in enumerate(sizes)}
    nodes = Guess(start.name, np.asarray(value(X)).reshape(5, K + 1), U_opt, float(value(s)),
                  duals, path_times)  # fmt: skip
    return BoundResult(
        float(value(s)) if converged else None,
        status,
        converged,
        t0 + problem.step_s * np.arange(n_steps + 1),
        x_all,
        np.repeat(U_opt, per, axis=1).T,
        int(stats["iter_count"]),
        time.perf_counter() - wall,
        start.name,
        nodes,
    )


def coarse(problem: BoundProblem, step_s: float) -> BoundProblem:
    """``problem`` on a coarser plant: communication and RK4 steps of ``step_s`` (s), the same
    input intervals. Its solutions are starting points, never bounds."""
    return replace(problem, step_s=step_s, max_substep_s=step_s)
