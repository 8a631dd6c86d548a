"""Verification of the preview mode's loop along its plans.

The preview law (:mod:`morphsim.preview.law`) flies the paper's gains ``K(p)`` about a plan
through the morph rather than about the trim of the current shape. Its loop, frozen at a
sample ``t`` of the window, is ``A(t) + B(t) K(p(t))``, with ``A(t)``, ``B(t)`` the plant's
Jacobians at the plan's state and inputs there (not at a trim: along the plan the aircraft is
manoeuvring). This module makes, for each plant, the plan the law converges to when its
estimate is exact (its first re-plan at the morph's start: sequential linear programs from
the nominal plan, :func:`~morphsim.preview.replan.converge`) and checks that loop at every
``stride``-th controller sample, with :func:`~morphsim.design.flown.check_loops`.

``det(A + B K) = phi det(K_I)`` holds about any point, so the argument of
:mod:`morphsim.design.flown` carries over: where the plan's own ``phi`` has the other sign
than the nominal trim's (whose sign ``K_I`` follows), no gain scheduled on ``p`` can make the
frozen loop stable, and those samples are counted apart (``forced``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from morphsim.aircraft.dynamics import NOMINAL, Perturbation
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.design.flown import LoopCheck, check_loops, path_plants, phi
from morphsim.util import interpolate_table

__all__ = ["plan_jacobians", "preview_loops", "preview_plan"]


def preview_plan(params: AircraftParameters, plan, perturbation: Perturbation):
    """The plan the preview law flies on ``perturbation``'s plant when its estimate is exact:
    its first re-plan at the window's start (:class:`~morphsim.preview.replan.Plan`)."""
    from morphsim.aircraft.trim import operating_point
    from morphsim.optimal.bound import input_limits
    from morphsim.preview.blocks import BlockPlant
    from morphsim.preview.replan import converge
    from morphsim.preview.weights import perturbation_of, weights_of

    p = perturbation_of(weights_of(perturbation))  # what the law's estimate converges to
    s = plan.schedule
    start = operating_point(params, *s.start, perturbation=p)
    end = operating_point(params, *s.end, perturbation=p)
    plant = BlockPlant(params, s, plan.t0_s, plan.step_s, plan.per, plan.blocks, p)
    low, high = input_limits(params)
    refs = (start.V_mps, start.h_m)
    return converge(plant, plan.x, plan.u, np.asarray(start.state), np.asarray(end.state),
                    refs, low, high)  # fmt: skip


def plan_jacobians(params, plan, flown, perturbation: Perturbation, stride: int):
    """The times (n,), shapes (n, 2) and the augmented Jacobians ``A`` (n, 7, 7), ``B``
    (n, 7, 2) of the plant at every ``stride``-th sample of the plan ``flown`` (a
    :class:`~morphsim.preview.replan.Plan` over ``plan``'s blocks), by complex step."""
    from morphsim.aircraft.dynamics import state_derivative
    from morphsim.aircraft.linearize import augment, complex_step_jacobian

    states = np.concatenate([flown.x[:1], flown.path.reshape(-1, 5)[:-1]])
    inputs = np.repeat(flown.u, plan.per, axis=0)
    k = np.arange(0, len(inputs), stride)
    times = plan.t0_s + plan.step_s * k
    A = np.empty((len(k), 7, 7))
    B = np.empty((len(k), 7, 2))
    shapes = np.empty((len(k), 2))
    for n, (t, x, u) in enumerate(zip(times, states[k], inputs[k], strict=True)):
        morph = plan.schedule(float(t))
        shapes[n] = morph.sweep_ratio, morph.span_ratio

        def f(xx, uu, morph=morph):
            return np.array(state_derivative(xx, uu[0], uu[1], params, morph, perturbation))

        A5 = complex_step_jacobian(lambda xx, u=u: f(xx, u), x)
        B5 = complex_step_jacobian(lambda uu, x=x: f(x, uu), u)
        A[n], B[n] = augment(A5, B5)
    return times, shapes, A, B


def preview_loops(
    params: AircraftParameters,
    sweep_grid: np.ndarray,
    span_grid: np.ndarray,
    gain_table: np.ndarray,
    plan,
    perturbations: dict[str, Perturbation],
    stride: int = 5,
    path_knots: int = 1001,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
) -> dict[str, LoopCheck]:
    """One :class:`~morphsim.design.flown.LoopCheck` per plant of ``perturbations`` along the
    preview plan of ``plan`` (a :class:`~morphsim.preview.law.NominalPlan`): the loop the
    preview law flies, frozen at every ``stride``-th sample (module docstring). Each check's
    ``extra`` has the plan's own figures (its s, the programs, its time span)."""
    say = progress or (lambda _msg: None)
    out = {}
    nominal_phi = None
    for name, p in perturbations.items():
        flown = preview_plan(params, plan, p)
        times, shapes, A, B = plan_jacobians(params, plan, flown, p, stride)
        if nominal_phi is None:  # the trim's phi at the same samples: what K_I's sign follows
            A0, B0 = path_plants(params, plan.schedule, shapes, [NOMINAL], path_knots, workers)
            nominal_phi = phi(A0[0], B0[0])
        K = interpolate_table(sweep_grid, span_grid, gain_table, shapes[:, 0], shapes[:, 1])
        extra = {"plan_s": flown.s, "plan_programs": flown.programs,
                 "time_range_s": [float(times[0]), float(times[-1])]}  # fmt: skip
        out[name] = check_loops(f"preview:{name}", shapes, A, B, K, norms=False, extra=extra,
                                phi_nominal=nominal_phi)  # fmt: skip
        say(f"preview loop, plant {name}: {out[name].unstable.sum()} of {len(times)} unstable")
    return out
