"""State-feedback gains designed along a plan, for the preview mode's feedback.

The paper's gains ``K(p)`` are scheduled on the trim of the shape. Along a plan the aircraft
manoeuvres off that trim, and on a perturbed plant even its trim is another one, so the
frozen loop ``A(t) + B(t) K(p(t))`` about the plan is poorly damped, or unstable near the
singular curve, wherever the plan leaves the nominal trims (docs/controller_design.md). The
preview mode designs its gains where it flies instead: an LQR gain on the controller's own
model (its estimate of the plant), linearized at the plan's state and inputs.

* Nodes: every block's start. The gain of a node is held until the next one.
* Refinement: the held gain is checked against the model at every ``probe``-th sample of its
  block. Where that frozen loop is unstable, or damped below ``damping``, every sample of the
  block becomes a node. This happens next to the singular curve, where ``phi`` changes sign
  within a block and no gain held from the block's start can follow it.

The weights are Bryson's: each state and input in units of the deviation that is acceptable
(``STATE_SCALES``, ``INPUT_SCALES``). The Riccati equation is solved for all nodes at once
through the stable invariant subspace of the Hamiltonian (numpy only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphsim.aircraft.dynamics import derivative
from morphsim.control.linalg import min_damping
from morphsim.errors import ComputationError
from morphsim.numerics import ARRAY
from morphsim.preview.blocks import STEPS_U, STEPS_X, BlockPlant, _take
from morphsim.preview.replan import sample_states
from morphsim.records import value_equality

__all__ = ["PlanGains", "care", "jacobians", "lqr", "plan_gains"]

#: Acceptable deviations (Bryson's rule): V 1 m/s, alpha 0.01 rad, q 0.1 rad/s, theta 0.01 rad,
#: h 1 m, the integrals of the V and h errors 1 m s each; elevator 0.1 rad, throttle 10 %.
STATE_SCALES = np.array((1.0, 0.01, 0.1, 0.01, 1.0, 1.0, 1.0))
INPUT_SCALES = np.array((0.1, 10.0))
Q_WEIGHTS = np.diag(STATE_SCALES**-2.0)
R_WEIGHTS = np.diag(INPUT_SCALES**-2.0)
#: The damping below which a node's held gain refines its block (the design's sector, 0.35,
#: above the check's 0.3), and the samples between the probes of a held gain.
DAMPING, PROBE = 0.35, 5


def care(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The stabilizing solutions ``P`` (n, 7, 7) of ``A'P + PA - PBR^-1B'P + Q = 0`` for the
    stacks ``A`` (n, 7, 7), ``B`` (n, 7, 2), from the stable eigenvectors of the Hamiltonian.
    :class:`ComputationError` where a point has no stabilizing solution (an eigenvalue on the
    imaginary axis: the model is not stabilizable there)."""
    m = A.shape[-1]
    G = B @ np.linalg.solve(R, np.swapaxes(B, -1, -2))
    At = np.swapaxes(A, -1, -2)
    H = np.concatenate([np.concatenate([A, -G], -1),
                        np.concatenate([-np.broadcast_to(Q, A.shape), -At], -1)], -2)  # fmt: skip
    w, V = np.linalg.eig(H)
    order = np.argsort(w.real, axis=-1)
    stable = np.take_along_axis(w.real, order, -1)
    # Hamiltonian eigenvalues pair as (w, -w): m on each side unless one is on the axis.
    split = np.abs(stable[:, m - 1 : m + 1]).min(axis=-1)
    scale = np.abs(w).max(axis=-1)
    bad = ~(split > 1e-9 * scale)
    if bad.any():
        raise ComputationError(
            f"no stabilizing Riccati solution at node {int(np.argmax(bad))}: an eigenvalue of "
            "the Hamiltonian is on the imaginary axis (the model is not stabilizable there)"
        )
    Vs = np.take_along_axis(V, order[:, None, :m], -1)
    X1, X2 = Vs[:, :m], Vs[:, m:]
    P = np.linalg.solve(np.swapaxes(X1, -1, -2), np.swapaxes(X2, -1, -2)).real
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def lqr(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The LQR gains ``K`` (n, 2, 7) of the stacks ``A``, ``B`` with the module's weights,
    as the laws take them: ``du = K x``, the loop ``A + B K``."""
    P = care(A, B, Q_WEIGHTS, R_WEIGHTS)
    return -np.linalg.solve(R_WEIGHTS, np.swapaxes(B, -1, -2) @ P)


def jacobians(terms, states: np.ndarray, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The augmented Jacobians ``A`` (n, 7, 7), ``B`` (n, 7, 2) of the model at ``states``
    (n, 5) and ``inputs`` (n, 2), ``terms`` the shape terms of each point (lanes over the n
    points, or one shape's floats), by central differences (the steps of the block model)."""
    x, u = np.asarray(states, float), np.asarray(inputs, float)
    n = len(x)
    dx = np.concatenate([np.zeros((1, 5)), np.diag(STEPS_X), -np.diag(STEPS_X),
                         np.zeros((4, 5))])  # fmt: skip
    du = np.concatenate([np.zeros((11, 2)), np.diag(STEPS_U), -np.diag(STEPS_U)])
    X = (x[None] + dx[:, None]).reshape(-1, 5)
    U = (u[None] + du[:, None]).reshape(-1, 2)
    lanes = _take(terms, np.tile(np.arange(n), len(dx)))
    f = np.stack(derivative(ARRAY, lanes, *X.T, *U.T), axis=-1).reshape(len(dx), n, 5)
    A = np.zeros((n, 7, 7))
    B = np.zeros((n, 7, 2))
    A[:, :5, :5] = np.moveaxis((f[1:6] - f[6:11]) / (2.0 * STEPS_X[:, None, None]), 0, -1)
    B[:, :5, :] = np.moveaxis((f[11:13] - f[13:15]) / (2.0 * STEPS_U[:, None, None]), 0, -1)
    A[:, 5, 0] = 1.0  # the integrals of the V and h errors (eq. 19)
    A[:, 6, 4] = 1.0
    return A, B


@value_equality
@dataclass(frozen=True)
class PlanGains:
    """Gains along a plan: ``samples`` (n,) the nodes, as communication steps from the
    plan's window start, ascending; ``K`` (n, 2, 7) their gains, ``A`` (n, 7, 7) and ``B``
    (n, 7, 2) the model there; ``refined`` the blocks whose every sample is a node."""

    samples: np.ndarray
    K: np.ndarray
    A: np.ndarray
    B: np.ndarray
    refined: tuple[int, ...]

    def nodes(self, samples) -> np.ndarray:
        """The node whose gain flies at each of ``samples`` (the last at or before it)."""
        return np.maximum(np.searchsorted(self.samples, samples, side="right") - 1, 0)

    def node(self, sample: int) -> int:
        """The node whose gain flies at ``sample``."""
        return int(self.nodes(sample))


def _at_samples(plant: BlockPlant, plan, samples: np.ndarray):
    """The plan's states (n, 5), inputs (n, 2) and the model's Jacobians at ``samples``
    (communication steps from the window's start, within the plan's blocks)."""
    block, step = np.divmod(samples, plant.per)
    states = sample_states(plan)[samples - plan.first * plant.per]
    inputs = plan.u[block - plan.first]
    A = np.empty((len(samples), 7, 7))
    B = np.empty((len(samples), 7, 2))
    for i in np.unique(step):  # the shape terms of step i, lanes over the blocks
        at = np.flatnonzero(step == i)
        terms = _take(plant.shape_terms(int(i)), block[at])
        A[at], B[at] = jacobians(terms, states[at], inputs[at])
    return A, B


def _held_fails(A: np.ndarray, B: np.ndarray, K: np.ndarray, damping: float) -> np.ndarray:
    """Where the frozen loops ``A + B K`` are unstable or damped below ``damping``."""
    poles = np.linalg.eigvals(A + B @ K)
    return (poles.real.max(axis=-1) >= 0.0) | (min_damping(poles) < damping)


def plan_gains(plant: BlockPlant, plan, damping: float = DAMPING, probe: int = PROBE) -> PlanGains:
    """:class:`PlanGains` along ``plan`` (a :class:`~morphsim.preview.replan.Plan` of
    ``plant``'s blocks): nodes at the blocks' starts, every sample of a block where the held
    gain fails its probes (module docstring)."""
    per, n = plant.per, len(plan.u)
    starts = (plan.first + np.arange(n)) * per
    A0, B0 = _at_samples(plant, plan, starts)
    K0 = lqr(A0, B0)
    offsets = np.arange(probe, per, probe)
    probes = (starts[:, None] + offsets[None]).ravel()
    Ap, Bp = _at_samples(plant, plan, probes)
    fails = _held_fails(Ap, Bp, np.repeat(K0, len(offsets), axis=0), damping)
    refined = np.flatnonzero(fails.reshape(n, len(offsets)).any(axis=1))
    if not len(refined):
        return PlanGains(starts, K0, A0, B0, ())
    inner = (starts[refined][:, None] + np.arange(1, per)[None]).ravel()
    Ai, Bi = _at_samples(plant, plan, inner)
    samples = np.concatenate([starts, inner])
    order = np.argsort(samples, kind="stable")
    A = np.concatenate([A0, Ai])[order]
    B = np.concatenate([B0, Bi])[order]
    K = np.concatenate([K0, lqr(Ai, Bi)])[order]
    return PlanGains(samples[order], K, A, B, tuple(int(plan.first + j) for j in refined))
