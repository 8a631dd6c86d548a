"""Anti-windup of the control laws' integrators: conditional integration.

While a channel is saturated, an integrator is frozen for the period if its increment would push
that channel's command further beyond the limit. "Further" is judged with the law's linear gain on
the integrator: ``K(p)[:, 5:7]`` for the error integrals under H-infinity, ISMC and AISMC (on the
sliding surface they act through the equivalent control ``u_eq = K x``),
``-(S B)^-1 diag(k2 + k1 slope) S[:, 5:7]`` under SMC, and ``g (E B)^-1 F`` for the integral of
``e`` inside the ISMC/AISMC sliding variable. The AISMC adaptation is also paused while any channel
is saturated (by default), so the estimates do not learn the actuator limit as a model error.

The flags and integrators are bools and floats for one run, lane masks and lane arrays for a batch
(:mod:`morphsim.numerics`). This module is part of the numpy-only core that the FMUs carry
(:mod:`morphsim.util`).
"""

from __future__ import annotations

__all__ = ["NOT_FROZEN", "integrated", "pushes_further", "unsaturated"]

#: One run's "no integrator frozen" (the common case): :func:`integrated` knows it by identity.
NOT_FROZEN = (False, False)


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
    if frozen is NOT_FROZEN:  # one run, nothing frozen: the common case, without selects
        return values[0] + increment[0], values[1] + increment[1]
    return (
        values[0] + ns.where(frozen[0], 0.0, increment[0]),
        values[1] + ns.where(frozen[1], 0.0, increment[1]),
    )
