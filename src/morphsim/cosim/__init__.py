"""Co-simulation of FMI 2.0 co-simulation FMUs arranged as SSP 1.0 systems (generic)."""
