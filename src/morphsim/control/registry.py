"""The one registry of the control laws: keys, names, FMUs, gains and diagnostic outputs.

Every reader (the command line, the controller FMUs and their build, scenarios, sweeps, figures
and the report) takes a law's names and interface from here, so that a law is named in one
place. Each law is a :class:`LawSpec`:

=========  ============  =========  ================  ==========================
key        display name  FMU model  class             gains
=========  ============  =========  ================  ==========================
``aismc``  AISMC         AISMC      ``AISMCLaw``      mu, delta, eta, epsilon
``ismc``   ISMC          ISMC       ``ISMCLaw``       mu, delta
``smc``    SMC           SMC        ``SMCLaw``        k2, phi
``hinf``   LFR-H∞        LFRHinf    ``HInfLaw``       none
=========  ============  =========  ================  ==========================

This module is part of the numpy-only core that the FMUs carry (:mod:`morphsim.util`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from morphsim.control import laws
from morphsim.control.data import ControllerData
from morphsim.control.smc import SMCLaw
from morphsim.errors import InputError

__all__ = [
    "AISMC",
    "HINF",
    "ISMC",
    "LAWS",
    "SMC",
    "Diagnostic",
    "Gain",
    "LawSpec",
    "law_spec",
    "make_law",
    "spec_of",
]


@dataclass(frozen=True)
class Gain:
    """A tunable gain of a law: its keyword, default, unit, meaning and valid range.

    The range is what the controller FMU accepts for the parameter of this name (a law may
    refuse more, e.g. ``mu = 0``, when it is built).
    """

    name: str
    default: float
    unit: str
    description: str
    low: float
    high: float


@dataclass(frozen=True)
class Diagnostic:
    """A diagnostic output of a controller FMU: the key ``key`` of the law's diagnostics."""

    name: str
    unit: str
    description: str
    key: str


@dataclass(frozen=True)
class LawSpec:
    """One control law and everything the package needs to name, build and export it.

    Attributes
    ----------
    key
        The law's identifier: command line, scenario and sweep files, run names, results.
    display_name
        The name shown to people: figures, captions, the report, the FMU description.
    fmu_model
        The model identifier of its FMU (``<fmu_model>.fmu``).
    law_class
        The :class:`~morphsim.control.laws.ControlLaw` subclass.
    gains
        Its tunable gains (keywords of :func:`make_law`, parameters of its FMU).
    diagnostics
        The diagnostic outputs its FMU exports beside the commands: only what the law computes.
    surface_weights
        Whether the integral sliding-surface weights ``F`` are FMU parameters (ISMC, AISMC).
    factory
        ``factory(data, **gains)`` builds the law when its constructor does not take the gains
        as keywords; None: ``law_class(data, **gains)``.
    integral_action
        Whether the law acts on the error integrals, and so holds a commanded step without a
        steady offset (the conventional SMC does not): a commanded run's limits apply then
        (:data:`morphsim.analysis.metrics.COMMAND_LIMITS`).
    """

    key: str
    display_name: str
    fmu_model: str
    law_class: type[laws.ControlLaw]
    gains: tuple[Gain, ...] = ()
    diagnostics: tuple[Diagnostic, ...] = ()
    surface_weights: bool = False
    factory: Callable[..., laws.ControlLaw] | None = None
    integral_action: bool = True

    @property
    def gain_names(self) -> tuple[str, ...]:
        """The names of :attr:`gains`, in order."""
        return tuple(g.name for g in self.gains)

    @property
    def defaults(self) -> dict[str, float]:
        """Gain name -> default value."""
        return {g.name: g.default for g in self.gains}

    def build(self, data: ControllerData, gains: Mapping[str, float]) -> laws.ControlLaw:
        """The law on ``data`` with every gain given (no defaults, no checks: see
        :func:`make_law`)."""
        make = self.factory or self.law_class
        return make(data, **gains)


def _aismc(
    data: ControllerData, mu: float, delta: float, eta: float, epsilon: float
) -> laws.AISMCLaw:
    return laws.AISMCLaw(data, laws.AISMCGains(mu, delta, eta, epsilon))


_P = laws.PAPER_AISMC  # the paper's eq. (71)
_MU = Gain("mu", _P.mu, "1", "Switching gain mu, eq. (52)", 0.0, 1e6)
_DELTA = Gain("delta", _P.delta, "1/s", "Reaching gain delta, eq. (52)", 0.0, 1e6)
# H-infinity has no sliding variable, only AISMC adapts, and SMC's sigma = S x is not the
# integral surface s, so it gets a name of its own.
_S_NORM = Diagnostic("s_norm", "1", "Norm of the integral sliding variable s, eq. (26)", "s_norm")

AISMC = LawSpec(
    key="aismc",
    display_name="AISMC",
    fmu_model="AISMC",
    law_class=laws.AISMCLaw,
    gains=(
        _MU,
        _DELTA,
        Gain("eta", _P.eta, "1", "Adaptation gain eta, eq. (54)", 0.0, 1e6),
        Gain("epsilon", _P.epsilon, "1", "Adaptation gain epsilon, eq. (55)", 0.0, 1e6),
    ),
    diagnostics=(
        _S_NORM,
        Diagnostic("A_hat", "1", "Adaptive estimate A_hat, eq. (54)", "A_hat"),
        Diagnostic("w_hat", "1", "Adaptive estimate w_hat, eq. (55)", "w_hat"),
    ),
    surface_weights=True,
    factory=_aismc,
)
ISMC = LawSpec(
    key="ismc",
    display_name="ISMC",
    fmu_model="ISMC",
    law_class=laws.ISMCLaw,
    gains=(_MU, _DELTA),
    diagnostics=(_S_NORM,),
    surface_weights=True,
)
SMC = LawSpec(
    key="smc",
    display_name="SMC",
    fmu_model="SMC",
    law_class=SMCLaw,
    gains=(
        Gain("k2", 20.0, "1/s", "Linear reaching gain k2", 1e-9, 1e6),
        Gain("phi", 0.01, "1", "Boundary-layer width phi", 1e-9, 1e6),
    ),
    diagnostics=(
        Diagnostic("sigma_norm", "1", "Norm of the sliding variable sigma = S x", "sigma_norm"),
    ),
    integral_action=False,
)
HINF = LawSpec(key="hinf", display_name="LFR-H∞", fmu_model="LFRHinf", law_class=laws.HInfLaw)

#: Law key -> :class:`LawSpec`, in the fixed order of tables, figures and the FMU build.
LAWS: Mapping[str, LawSpec] = MappingProxyType({s.key: s for s in (AISMC, ISMC, SMC, HINF)})


def law_spec(key: str) -> LawSpec:
    """The :class:`LawSpec` of ``key``; :class:`~morphsim.errors.InputError` names a bad key
    and the valid ones."""
    try:
        return LAWS[key]
    except (KeyError, TypeError):  # TypeError: an unhashable key
        raise InputError(f"unknown control law {key!r}; valid laws: {', '.join(LAWS)}") from None


def spec_of(law: laws.ControlLaw) -> LawSpec:
    """The :class:`LawSpec` of a built law (by its exact class: AISMC subclasses ISMC); a law
    wrapped by another (command shaping, the preview mode) is its ``feedback``'s."""
    while not isinstance(law, laws.ControlLaw) and hasattr(law, "feedback"):
        law = law.feedback
    spec = next((s for s in LAWS.values() if type(law) is s.law_class), None)
    if spec is None:
        raise InputError(f"{type(law).__name__} is not a registered control law")
    return spec


def make_law(key: str, data: ControllerData, **gains: float) -> laws.ControlLaw:
    """The control law ``key`` on controller data, its gains at their defaults unless given.

    Parameters
    ----------
    key
        A key of :data:`LAWS`.
    data
        The controller design (:class:`~morphsim.control.ControllerData`).
    **gains
        Gains of the law (:attr:`LawSpec.gains`), each finite and within its range.

    Raises
    ------
    InputError
        For an unknown law or gain (naming the valid ones) or a gain outside its range.
    """
    spec = law_spec(key)
    unknown = sorted(set(gains) - set(spec.gain_names))
    if unknown:
        valid = ", ".join(spec.gain_names) or "none"
        raise InputError(
            f"control law {key!r} has no gain {', '.join(unknown)}; its gains: {valid}"
        )
    for name, value in gains.items():
        g = spec.gains[spec.gain_names.index(name)]
        number = isinstance(value, numbers.Real) and not isinstance(value, bool)
        if not (number and math.isfinite(value) and g.low <= value <= g.high):
            raise InputError(
                f"control law {key!r}: {name} = {value!r} must be a number in "
                f"[{g.low:g}, {g.high:g}]"
            )
    return spec.build(data, {**spec.defaults, **gains})
