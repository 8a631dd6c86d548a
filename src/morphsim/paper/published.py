"""The paper's published values (Section V, eqs. 73-75; notes.md) that the report sets our
figures against.
"""

from __future__ import annotations

from morphsim.control.registry import AISMC, HINF

__all__ = ["FITS_WITHIN", "PAPER_CASE1_AISMC", "PAPER_CASE2", "PAPER_RATIOS", "PUBLISHED"]

#: The paper's published values (Section V; notes.md).
PAPER_CASE1_AISMC = {"max_abs_dV_mps": 0.0004, "max_abs_dH_m": 0.014}
PAPER_CASE2 = {
    AISMC.key: {
        "max_abs_dV_mps": 0.01,
        "max_abs_dH_m": 0.02,
        "max_abs_dalpha_deg": 3.0,
        "max_abs_dq_degps": 0.13,
        "settling_time_s": 1.2,
    },
    HINF.key: {
        "max_abs_dV_mps": 0.20,
        "max_abs_dH_m": 0.15,
        "max_abs_dalpha_deg": 4.5,
        "max_abs_dq_degps": 0.13,
        "settling_time_s": 3.8,
    },
}
#: The published values the two plants are set against: (case, law, metric) -> (value, bound);
#: ``bound`` marks the paper's "<" (case 1), else the value is its "about".
PUBLISHED = {
    ("case1", AISMC.key, "max_abs_dV_mps"): (0.0004, True),
    ("case1", AISMC.key, "max_abs_dH_m"): (0.014, True),
    **{("case2", law, key): (PAPER_CASE2[law][key], False)
       for law in (AISMC.key, HINF.key) for key in ("max_abs_dV_mps", "max_abs_dH_m")},
}  # fmt: skip
#: Within this factor of a published "about" value, a plant's figure is said to fit it.
FITS_WITHIN = 2.0
#: The paper's own case-2 worst-case ratios AISMC / H-infinity (eqs. 73-75).
PAPER_RATIOS = {
    k: PAPER_CASE2[AISMC.key][k] / PAPER_CASE2[HINF.key][k]
    for k in ("max_abs_dV_mps", "max_abs_dH_m", "settling_time_s")
}
