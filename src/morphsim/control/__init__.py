"""Closed-loop control of the morphing aircraft: morphing schedule, control laws, simulation.

The registry of the four laws (:mod:`morphsim.control.registry`) is re-exported here.
"""

from morphsim.control.registry import (
    AISMC,
    HINF,
    ISMC,
    LAWS,
    SMC,
    Diagnostic,
    Gain,
    LawSpec,
    law_spec,
    make_law,
)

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
]
