"""A fixed-step co-simulation master for SSP 1.0 systems of FMI 2.0 co-simulation FMUs (fmpy).

Generic: nothing here knows what the FMUs model. The roles are kept apart, as in libcosim:

* the *system* (:mod:`~morphsim.cosim.system`): :func:`load` reads, unpacks, instantiates and
  parameterizes an SSP system and resolves its connections (Real, Integer, Boolean, String),
  refusing what it cannot carry;
* the *algorithm* (:mod:`~morphsim.cosim.algorithms`): Gauss-Seidel in dependency order
  (default) or Jacobi, exchanging the connections through typed get/set batches and stepping
  the FMUs (an FMU's request to end is a normal end);
* the *observers* (:mod:`~morphsim.cosim.observers`): the Recorder of every output;
* the *manipulator*: only the parameter values that
  :meth:`~morphsim.cosim.system.System.reset` sets before a run (no overrides during one);
* the *execution* (:mod:`~morphsim.cosim.execution`): :func:`simulate`, the run loop and its
  fault handling on a loaded system, and :func:`run`, which loads, simulates, frees and writes;
* the results (:mod:`~morphsim.cosim.results`): :class:`RunResult`, and on disk
  :func:`write_results`, CSV and metadata.

:mod:`~morphsim.cosim.ssp` writes the systems.
"""

from morphsim.cosim.execution import run, simulate
from morphsim.cosim.results import RunResult, write_results
from morphsim.cosim.system import CosimError, CosimInputError, fmus_loaded, load

__all__ = [
    "CosimError",
    "CosimInputError",
    "RunResult",
    "fmus_loaded",
    "load",
    "run",
    "simulate",
    "write_results",
]
