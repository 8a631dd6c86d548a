"""Sampled control laws of the paper (Section IV) on the TP-scheduled LPV model: the index.

All four laws act on the 7-state deviation model of eqs. (18)-(21) with
``u = u_trim(lambda, xi) + du``; each lives in a module of its own, beside what they share:

* :class:`HInfLaw` (:mod:`morphsim.control.hinf`): the gain-scheduled state feedback
  ``du = K(p) x`` (LFR-H-infinity, eq. 29).
* :class:`ISMCLaw` (:mod:`morphsim.control.ismc`): the integral sliding mode law of eq. (52)
  without adaptation.
* :class:`AISMCLaw` (:mod:`morphsim.control.ismc`): eq. (52) with the adaptive rates of
  eqs. (54)-(55).
* :class:`SMCLaw` (:mod:`morphsim.control.smc`): a conventional (non-integral) sliding mode
  law, the paper's baseline of ref. [7].
* :class:`ControlLaw` and :class:`Sample` (:mod:`morphsim.control.base`): the deviation model,
  scheduling, the discrete sample, saturation; the anti-windup in
  :mod:`morphsim.control.antiwindup` and the small linear algebra on rows in
  :mod:`morphsim.control.linalg`.

Every name is re-exported here, so that ``from morphsim.control.laws import ...`` reaches any law.
This module is part of the numpy-only core that the FMUs carry (:mod:`morphsim.util`).
"""

from __future__ import annotations

# Every name laws.py held before the split, importable here still; the helpers outside
# __all__ are re-exported as ``name as name``.
from morphsim.control.antiwindup import integrated as integrated
from morphsim.control.antiwindup import pushes_further as pushes_further
from morphsim.control.antiwindup import unsaturated as unsaturated
from morphsim.control.base import MEASUREMENT_NAMES, N_INPUTS, N_STATES, ControlLaw, Sample
from morphsim.control.hinf import HInfLaw
from morphsim.control.ismc import PAPER_AISMC, AISMCGains, AISMCLaw, ISMCLaw, reaching_gain
from morphsim.control.ismc import Reaching as Reaching
from morphsim.control.ismc import Surface as Surface
from morphsim.control.linalg import MAX_CONDITION, IllConditionedError, checked_inverse, matvec
from morphsim.control.linalg import singular_values_2 as singular_values_2
from morphsim.control.linalg import unit_rows as unit_rows
from morphsim.control.smc import SMCLaw

__all__ = [
    "MAX_CONDITION",
    "MEASUREMENT_NAMES",
    "N_INPUTS",
    "N_STATES",
    "PAPER_AISMC",
    "AISMCGains",
    "AISMCLaw",
    "ControlLaw",
    "HInfLaw",
    "ISMCLaw",
    "IllConditionedError",
    "SMCLaw",
    "Sample",
    "checked_inverse",
    "matvec",
    "reaching_gain",
]
