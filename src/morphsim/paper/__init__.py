"""The main job: design (cached), FMUs, the paper's case 1 and case 2, and a Markdown report
with the figures, our metrics beside the paper's published values (Section V, eqs. 73-75).

One concept per module, each importing only those before it in this list:

* :mod:`~morphsim.paper.published`: the paper's published values and ratios;
* :mod:`~morphsim.paper.tables`: the report's tables of the runs and their readings;
* :mod:`~morphsim.paper.verdicts`: each claim judged against its target (:class:`Verdict`);
* :mod:`~morphsim.paper.report`: :func:`write_report`, ``report.md`` and its sections;
* :mod:`~morphsim.paper.pipeline`: :func:`run_paper`, the stages, and :func:`load_build_fmus`.

Every name is re-exported here. A test that monkeypatches one must patch it in the module that
calls it (``morphsim.paper.pipeline.write_report``, not ``morphsim.paper.write_report``).
"""

from morphsim.paper.pipeline import ROOT, load_build_fmus, run_paper, trim_feasibility
from morphsim.paper.published import (
    FITS_WITHIN,
    PAPER_CASE1_AISMC,
    PAPER_CASE2,
    PAPER_RATIOS,
    PUBLISHED,
)
from morphsim.paper.report import mechanism, sampling_note, write_report
from morphsim.paper.tables import (
    KEYS,
    SIGNALS,
    case1_table,
    case2_table,
    feasibility_table,
    held_table,
    held_until,
    paired_table,
    plants_table,
    readings,
)
from morphsim.paper.verdicts import SETTLED, Verdict, verdict_table, verdicts

__all__ = [
    "FITS_WITHIN",
    "KEYS",
    "PAPER_CASE1_AISMC",
    "PAPER_CASE2",
    "PAPER_RATIOS",
    "PUBLISHED",
    "ROOT",
    "SETTLED",
    "SIGNALS",
    "Verdict",
    "case1_table",
    "case2_table",
    "feasibility_table",
    "held_table",
    "held_until",
    "load_build_fmus",
    "mechanism",
    "paired_table",
    "plants_table",
    "readings",
    "run_paper",
    "sampling_note",
    "trim_feasibility",
    "verdict_table",
    "verdicts",
    "write_report",
]
