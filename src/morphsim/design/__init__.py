"""The control-design pipeline: LPV data, TP polytope, LFR, synthesis.

Modules, in pipeline order: :mod:`~morphsim.design.lpv` (Jacobian samples on the grid),
:mod:`~morphsim.design.tp` (TP model transformation), :mod:`~morphsim.design.polyfit`,
:mod:`~morphsim.design.lfr` and :mod:`~morphsim.design.wellposed` (polynomial fit, its LFR and
the LFR's well-posedness), :mod:`~morphsim.design.controllability`, :mod:`~morphsim.design.model`
(the design model and its artefact), :mod:`~morphsim.design.synthesis` (the LMI routes and their
building blocks), :mod:`~morphsim.design.frozen` (the deployed frozen-point route),
:mod:`~morphsim.design.verify` and :mod:`~morphsim.design.flown` (closed-loop checks at the
nodes and of the flown loop), :mod:`~morphsim.design.sliding` (sliding surfaces) and
:mod:`~morphsim.design.controllers` (the controller design and its artefact).
"""

# The submodules are imported by name; importing the package loads none of them (cvxpy is heavy).
__all__: list[str] = []
