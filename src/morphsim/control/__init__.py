"""Closed-loop control of the morphing aircraft: morphing schedule, control laws, simulation.

The registry of the four laws (:mod:`morphsim.control.registry`) is re-exported here.
"""

from morphsim.control import registry
from morphsim.control.registry import *  # noqa: F403 (the registry's public names)

__all__ = list(registry.__all__)
