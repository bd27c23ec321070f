"""The paper's studies as declarative configs (``definitions``), run as cells on Ray or in-process
(``runner``), with a Parquet results store (``store``) and aggregation over seeds (``aggregate``).

>>> from misreward.studies import run_study, load_results
>>> run_study("noise", "misreward_runs", workers=0)  # doctest: +SKIP
>>> load_results("misreward_runs").groupby(["study", "group"]).true_pref.mean()  # doctest: +SKIP
"""

from misreward.studies.aggregate import bootstrap_ci, iqm, summarize
from misreward.studies.definitions import (STUDIES, Block, Cell, Study, build_cells, get_study, load_study_file,
                                           select_blocks, study_names)
from misreward.studies.runner import StudyResult, run_study
from misreward.studies.store import load_results, summary

__all__ = ["STUDIES", "Block", "Cell", "Study", "StudyResult", "bootstrap_ci", "build_cells", "get_study", "iqm",
           "load_results", "load_study_file", "run_study", "select_blocks", "study_names", "summarize", "summary"]
