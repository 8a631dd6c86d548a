"""Sweeps: many runs over perturbations, manoeuvres and gains, on Dask (docs/sweeps.md)."""
