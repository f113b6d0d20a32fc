"""Reports of the experiments (paper section 5) as PNG figures and Markdown under `reports/`.

Per experiment directory (`lake/experiments/<experiment>/`, as `write_evaluation` and the
experiment assets write it), `report_e1` … `report_e6` write the figures into their folder and
return a `Section`; `report_training` does the same from model cards; `write_report` joins sections
into `report.md`. `method_table` and `robustness_table` are Tables 4 and 5 with 95 %
t-intervals over seeds and the paper's values (`PAPER_TABLE4`, `PAPER_TABLE5`) beside ours.

    reports = root.reports                      # figures go into reports/<experiment>/
    sections = [report_e1(exp / "e1_methods", reports / "e1_methods"), ...,
                report_training(cards, reports / "training")]
    write_report(sections, reports, {"profile": "quick"})   # reports/report.md
"""

from pipelines.reports.paper import PAPER_DECISION_TIME_MS, PAPER_TABLE4, PAPER_TABLE5
from pipelines.reports.document import Experiment, Section, write_report
from pipelines.reports.sections import (report_e1, report_e2, report_e3, report_e4, report_e5, report_e6,
                                        report_training)
from pipelines.reports.tables import (TABLE4_METRICS, TABLE5_METRICS, method_table, robustness_table, seed_table,
                                      t_quantile_975)

__all__ = ["Section", "Experiment", "report_e1", "report_e2", "report_e3", "report_e4", "report_e5", "report_e6",
           "report_training", "write_report", "method_table", "robustness_table", "seed_table", "t_quantile_975",
           "TABLE4_METRICS", "TABLE5_METRICS", "PAPER_TABLE4", "PAPER_TABLE5", "PAPER_DECISION_TIME_MS"]
