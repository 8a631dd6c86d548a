"""The controller's model of the aircraft over input holds: flown many at once, linearized.

A plan holds its inputs for ``per`` communication steps (a *block*; 50 steps of 2 ms, 0.1 s,
as the bound does). :class:`BlockPlant` flies the model kernel exactly as the aircraft FMU
steps it (the shape at each communication point, RK4 sub-steps, extrapolated within the
step), but for many blocks at once: every block from its own start state, as lanes of one
vectorized computation (:mod:`morphsim.numerics`). Linearizing a whole trajectory (each
block from its node, and from its node moved along each state and input direction, both
ways) is then 50 vectorized RK4 steps, not 150,000 scalar ones.

A :class:`BlockModel` is that linearization: for block ``j`` and step ``i`` within it, the
state ``R[j, i]`` reached from the node ``x_j`` under the held input ``u_j``, and its
sensitivities ``PX[j, i] = d x / d x_j`` and ``PU[j, i] = d x / d u_j``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from morphsim.aircraft.dynamics import MorphingState, Perturbation, shape_terms
from morphsim.aircraft.parameters import AircraftParameters
from morphsim.aircraft.stepper import rk4_held, shape_ahead, substeps
from morphsim.control.schedule import MorphingSchedule, morph_at
from morphsim.errors import ComputationError, InputError
from morphsim.numerics import ARRAY
from morphsim.records import value_equality

__all__ = ["BlockModel", "BlockPlant"]

#: Central-difference steps of the linearization (SI: m/s, rad, rad/s, rad, m; rad, %):
#: small against the model's curvature, large against the rounding of 1e4 m.
STEPS_X = np.array((1e-3, 1e-5, 1e-5, 1e-5, 1e-3))
STEPS_U = np.array((1e-5, 1e-3))


@value_equality
@dataclass(frozen=True)
class BlockModel:
    """A trajectory's blocks linearized: ``R`` (n, per, 5), ``PX`` (n, per, 5, 5) and ``PU``
    (n, per, 5, 2) for its n blocks (module docstring), SI units."""

    R: np.ndarray
    PX: np.ndarray
    PU: np.ndarray


def _take(terms, index: np.ndarray):
    """Shape terms of lanes ``index`` (the arrays among them indexed, the numbers kept)."""

    def pick(v):
        return v[index] if isinstance(v, np.ndarray) and v.ndim else v

    values = {f: pick(getattr(terms, f)) for f in terms._fields if f != "aero"}
    aero = type(terms.aero)(*(pick(v) for v in terms.aero))
    return type(terms)(aero=aero, **values)


class BlockPlant:
    """The controller's model over ``n_blocks`` blocks of ``per`` communication steps of
    ``step_s`` from ``t0_s``, at the plant weights of ``perturbation``.

    The shape terms of every step of every block are computed once (they depend on time
    alone); :meth:`fly` and :meth:`linearize` then take any block's lanes.
    """

    def __init__(
        self,
        params: AircraftParameters,
        schedule: MorphingSchedule,
        t0_s: float,
        step_s: float,
        per: int,
        n_blocks: int,
        perturbation: Perturbation,
        max_substep_s: float = 0.002,
    ) -> None:
        if not (isinstance(per, int) and per >= 1 and isinstance(n_blocks, int) and n_blocks >= 1):
            raise InputError(f"per = {per!r} and n_blocks = {n_blocks!r} must be integers >= 1")
        self.t0_s, self.step_s, self.per, self.n_blocks = float(t0_s), float(step_s), per, n_blocks
        self.perturbation = perturbation
        self._n_sub, self._dt = substeps(self.step_s, max_substep_s)
        s = schedule
        starts = self.t0_s + self.step_s * per * np.arange(n_blocks)
        #: terms[i][k]: the i-th step's k-th sub-step, lanes over the blocks
        self._terms = []
        for i in range(per):
            morph = MorphingState(*morph_at(ARRAY, starts + i * self.step_s, s.start_s,
                                            s.duration_s, *s.start, *s.end, s.profile))  # fmt: skip
            row = []
            for k in range(self._n_sub):
                at = morph if k == 0 else MorphingState(*shape_ahead(ARRAY, morph, k * self._dt))
                row.append(shape_terms(params, at, perturbation, "derived", ARRAY))
            self._terms.append(row)

    def shape_terms(self, step: int):
        """The shape terms at the start of communication step ``step`` of a block, lanes
        over all the blocks."""
        return self._terms[step][0]

    def fly(self, x0: np.ndarray, u: np.ndarray, blocks: np.ndarray) -> np.ndarray:
        """The states (L, per, 5) after each step of lanes flying block ``blocks[l]`` from
        ``x0[l]`` (L, 5) with ``u[l]`` (L, 2) held. A state that leaves the model's domain
        (a non-finite value, V <= 0) raises :class:`ComputationError`."""
        x0, u = np.asarray(x0, float), np.asarray(u, float)
        blocks = np.asarray(blocks, dtype=int)
        if blocks.min() < 0 or blocks.max() >= self.n_blocks:
            raise InputError(
                f"blocks {blocks.min()}..{blocks.max()} outside 0..{self.n_blocks - 1}"
            )
        x = [x0[:, c].copy() for c in range(5)]
        e, t = u[:, 0].copy(), u[:, 1].copy()
        out = np.empty((len(x0), self.per, 5))
        with np.errstate(all="ignore"):
            for i in range(self.per):
                for terms in self._terms[i]:
                    x = rk4_held(ARRAY, _take(terms, blocks), x, self._dt, e, t)
                out[:, i] = np.stack(x, axis=1)
        bad = ~np.all(np.isfinite(out), axis=(1, 2)) | np.any(out[:, :, 0] <= 0.0, axis=1)
        if bad.any():
            lane = int(np.argmax(bad))
            raise ComputationError(
                f"the model left its domain flying block {int(blocks[lane])} (from t = "
                f"{self.t0_s + self.step_s * self.per * int(blocks[lane]):g} s)"
            )
        return out

    def linearize(self, x_nodes: np.ndarray, u_nodes: np.ndarray, first: int = 0,
                  central: bool = True) -> BlockModel:  # fmt: skip
        """The :class:`BlockModel` of blocks ``first, first + 1, ...`` from the nodes
        ``x_nodes`` (n, 5) under ``u_nodes`` (n, 2), by central differences, or by forward
        ones (``central`` false: 8 lanes per block, not 15)."""
        xn, un = np.asarray(x_nodes, float), np.asarray(u_nodes, float)
        n = len(un)
        if xn.shape != (n, 5) or un.shape != (n, 2) or first + n > self.n_blocks:
            raise InputError(
                f"nodes {xn.shape} and inputs {un.shape} from block {first} do not fit "
                f"{self.n_blocks} blocks of 5 states and 2 inputs"
            )
        signs = (1.0, -1.0) if central else (1.0,)
        dirs = [(np.zeros(5), np.zeros(2))]
        for c in range(5):
            for sign in signs:
                d = np.zeros(5)
                d[c] = sign * STEPS_X[c]
                dirs.append((d, np.zeros(2)))
        for c in range(2):
            for sign in signs:
                d = np.zeros(2)
                d[c] = sign * STEPS_U[c]
                dirs.append((np.zeros(5), d))
        m = len(dirs)  # per block: the node, then each direction (both ways where central)
        X0 = np.concatenate([xn + dx for dx, _ in dirs])
        U0 = np.concatenate([un + du for _, du in dirs])
        blocks = np.tile(np.arange(first, first + n), m)
        out = self.fly(X0, U0, blocks).reshape(m, n, self.per, 5)
        R = out[0]
        PX = np.empty((n, self.per, 5, 5))
        PU = np.empty((n, self.per, 5, 2))
        w = len(signs)
        for c in range(5):
            back = out[2 + w * c] if central else R
            PX[..., c] = (out[1 + w * c] - back) / (w * STEPS_X[c])
        for c in range(2):
            back = out[2 + w * (5 + c)] if central else R
            PU[..., c] = (out[1 + w * (5 + c)] - back) / (w * STEPS_U[c])
        return BlockModel(R, PX, PU)
