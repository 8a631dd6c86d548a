"""The plant weights: the four numbers through which every perturbation of eq. (72) acts.

Divided by the mass factor ``k = 1 + Delta m``, the equations of motion are the nominal
ones with the thrust, the drag, the lift and the aerodynamic moment weighted::

    theta_D = (1 + Delta C_D) (1 + Delta Q) / k      theta_L = (1 + Delta C_L) (1 + Delta Q) / k
    theta_M = (1 + Delta C_M) (1 + Delta Q) / k      theta_T = 1 / k

(every mass and inertia scales with k, so the CG offsets and the first moment per unit mass
stay put). The map back is one-to-one: ``Delta m = 1 / theta_T - 1``, ``Delta C_X =
theta_X / theta_T - 1``, ``Delta Q = 0``. So an estimate of the four weights is a
:class:`~morphsim.aircraft.dynamics.Perturbation` the model kernels take as they are.
"""

from __future__ import annotations

import numpy as np

from morphsim.aircraft.dynamics import Perturbation
from morphsim.errors import InputError

__all__ = ["NOMINAL_WEIGHTS", "WEIGHT_NAMES", "perturbation_of", "weights_of"]

#: The weights' order: drag, lift, aerodynamic moment, thrust.
WEIGHT_NAMES = ("theta_D", "theta_L", "theta_M", "theta_T")
NOMINAL_WEIGHTS = np.ones(4)


def weights_of(p: Perturbation) -> np.ndarray:
    """The four weights (drag, lift, moment, thrust) of a perturbation."""
    k, q = 1.0 + p.mass, 1.0 + p.Q
    return np.array([(1.0 + p.CD) * q / k, (1.0 + p.CL) * q / k, (1.0 + p.CM) * q / k, 1.0 / k])


def perturbation_of(weights) -> Perturbation:
    """The perturbation (Delta Q = 0) that acts as ``weights`` do; each weight must be a
    finite number > 0."""
    w = np.asarray(weights, dtype=float)
    if w.shape != (4,) or not np.all(np.isfinite(w)) or not np.all(w > 0.0):
        shown = [float(v) for v in np.ravel(w)]
        raise InputError(
            f"plant weights {shown} must be four finite numbers > 0 ({', '.join(WEIGHT_NAMES)})"
        )
    d, lift, m, t = (float(v) for v in w)
    return Perturbation(CL=lift / t - 1.0, CD=d / t - 1.0, CM=m / t - 1.0, mass=1.0 / t - 1.0)
