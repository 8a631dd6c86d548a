"""The paper's gain-scheduled LFR-H-infinity law (eq. 29): :class:`HInfLaw`, ``du = K(p) x``.

The gain ``K(p)`` is the design's (:class:`~morphsim.control.data.ControllerData`), scheduled on
the shape; sampling, saturation and anti-windup are every law's (:mod:`morphsim.control.base`).

This module is part of the numpy-only core that the FMUs carry (:mod:`morphsim.util`).
"""

from __future__ import annotations

from morphsim.control.base import ControlLaw
from morphsim.control.linalg import matvec

__all__ = ["HInfLaw"]


class HInfLaw(ControlLaw):
    """Gain-scheduled state feedback ``du = K(p) x`` (the paper's LFR-H-infinity law)."""

    def _control(self, x, dt, sched):
        return matvec(sched.rows["K"], x), {"diagnostics": {}}
