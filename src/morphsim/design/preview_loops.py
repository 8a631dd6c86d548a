"""Verification of the preview mode's loop along its plans.

The preview law (:mod:`morphsim.preview.law`) flies its feedback about a plan through the
morph, with gains designed along that plan (:mod:`morphsim.preview.gains`): LQR gains of its
model at nodes of the plan, each held until the next. Its loop, frozen at a sample ``t`` of
the window, is ``A(t) + B(t) K(t)``, with ``A(t)``, ``B(t)`` the plant's Jacobians at the
plan's state and inputs there (by complex step, not the gains' own central differences) and
``K(t)`` the gain the law holds at that sample. This module makes, for each plant, the plan
the law converges to when its estimate is exact (its first re-plan at the morph's start:
sequential linear programs from the nominal plan, :func:`~morphsim.preview.replan.converge`),
the gains the law makes with it, and checks that loop at every ``stride``-th controller
sample, with :func:`~morphsim.design.flown.check_loops`.

``det(A + B K) = phi det(K_I)`` holds about any point, so a gain designed where ``phi`` has
one sign cannot hold the loop stable where it has the other: such samples (the plant's
``phi`` of the other sign than at the gain's node) are counted apart (``forced``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from morphsim.aircraft.dynamics import Perturbation
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.design.flown import LoopCheck, check_loops, phi

__all__ = ["plan_jacobians", "preview_loops", "preview_plan"]


def preview_plan(params: AircraftParameters, plan, perturbation: Perturbation):
    """The plan the preview law flies on ``perturbation``'s plant when its estimate is exact
    (its first re-plan at the window's start, :class:`~morphsim.preview.replan.Plan`), and
    the gains it makes along it (:class:`~morphsim.preview.gains.PlanGains`)."""
    from morphsim.aircraft.trim import operating_point
    from morphsim.optimal.bound import input_limits
    from morphsim.preview.blocks import BlockPlant
    from morphsim.preview.gains import plan_gains
    from morphsim.preview.replan import converge
    from morphsim.preview.weights import perturbation_of, weights_of

    p = perturbation_of(weights_of(perturbation))  # what the law's estimate converges to
    s = plan.schedule
    start = operating_point(params, *s.start, perturbation=p)
    end = operating_point(params, *s.end, perturbation=p)
    plant = BlockPlant(params, s, plan.t0_s, plan.step_s, plan.per, plan.blocks, p)
    low, high = input_limits(params)
    refs = (start.V_mps, start.h_m)
    flown = converge(plant, plan.x, plan.u, np.asarray(start.state), np.asarray(end.state),
                     refs, low, high)  # fmt: skip
    return flown, plan_gains(plant, flown)


def plan_jacobians(params, plan, flown, perturbation: Perturbation, stride: int):
    """The times (n,), shapes (n, 2) and the augmented Jacobians ``A`` (n, 7, 7), ``B``
    (n, 7, 2) of the plant at every ``stride``-th sample of the plan ``flown`` (a
    :class:`~morphsim.preview.replan.Plan` over ``plan``'s blocks), by complex step."""
    from morphsim.aircraft.dynamics import state_derivative
    from morphsim.aircraft.linearize import augment, complex_step_jacobian
    from morphsim.preview.replan import sample_states

    states = sample_states(flown)  # the reference the law flies at each sample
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
    plan,
    perturbations: dict[str, Perturbation],
    stride: int = 5,
    progress: Callable[[str], None] | None = None,
) -> dict[str, LoopCheck]:
    """One :class:`~morphsim.design.flown.LoopCheck` per plant of ``perturbations`` along the
    preview plan of ``plan`` (a :class:`~morphsim.preview.law.NominalPlan`): the loop the
    preview law flies, frozen at every ``stride``-th sample (module docstring). Each check's
    ``extra`` has the plan's own figures (its s, the programs, its time span) and the gains'
    (nodes, refined blocks, the largest gain)."""
    say = progress or (lambda _msg: None)
    out = {}
    for name, p in perturbations.items():
        flown, gains = preview_plan(params, plan, p)
        times, shapes, A, B = plan_jacobians(params, plan, flown, p, stride)
        nodes = gains.nodes(np.arange(len(times)) * stride)
        extra = {"plan_s": flown.s, "plan_programs": flown.programs,
                 "time_range_s": [float(times[0]), float(times[-1])],
                 "gain_nodes": len(gains.samples), "refined_blocks": list(gains.refined),
                 "max_gain_abs": float(np.abs(gains.K).max())}  # fmt: skip
        held = phi(gains.A[nodes], gains.B[nodes])  # the sign each held gain follows
        out[name] = check_loops(f"preview:{name}", shapes, A, B, gains.K[nodes], norms=False,
                                extra=extra, phi_followed=held)  # fmt: skip
        say(f"preview loop, plant {name}: {out[name].unstable.sum()} of {len(times)} unstable")
    return out
