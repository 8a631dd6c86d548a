"""The control-design pipeline: LPV data, TP polytope, LFR, synthesis."""
