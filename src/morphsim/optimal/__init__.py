"""Optimal control on the aircraft model with CasADi: the model written once.

The CasADi expressions come from the same kernels the FMUs and the batch engine run
(:mod:`morphsim.aircraft.dynamics`, :func:`morphsim.aircraft.stepper.rk4_held`), evaluated over
the CasADi math namespace (:data:`morphsim.optimal.symbolic.CASADI`) instead of floats or
arrays: no second, hand-copied model. :mod:`morphsim.optimal.transcription` turns the plant, as
the aircraft FMU steps it, into CasADi functions.

Not part of the FMU core: it imports CasADi.
"""
