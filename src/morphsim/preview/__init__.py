"""The morph-preview controller: a plan through the commanded morph, re-planned from the
measured state on a plant learnt from the measurements.

The paper's laws schedule on the trim of the current shape, which is singular where every
morph of the paper crosses (0.65, 0.28). The preview mode knows the commanded morph (the
schedule's parameters) and nothing of the perturbation:

* :mod:`morphsim.preview.weights`: the four plant weights a perturbation acts through;
* :mod:`morphsim.preview.blocks`: the controller's model flown over input holds, many at
  once, and its linearization along a trajectory;
* :mod:`morphsim.preview.replan`: the minimax linear program of one re-plan, and the
  sequential linear programming that converges it onto the model's own optimum;
* :mod:`morphsim.preview.estimator`: the weights learnt from the measurements;
* :mod:`morphsim.preview.law`: the two-degree-of-freedom law, the plan and its
  re-planning as the feedforward and a law of the paper as the feedback.

Re-planning uses Clarabel and scipy's sparse matrices: they are the preview mode's host
requirements. The paper mode imports nothing of this package.
"""
