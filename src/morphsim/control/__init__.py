"""Closed-loop control of the morphing aircraft: morphing schedule, control laws, simulation."""
