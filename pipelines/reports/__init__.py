"""Reports of the experiments (paper section 5) as PNG figures and Markdown under `reports/`.

The building blocks of a section (`document.Builder`, `parts`, `plots`, `tables`); each experiment's
own section lives with it (`pipelines/experiments/<name>.py`, its `report`), the training curves in
`training.report_training`; `write_report` joins the sections into `report.md`. `method_table` and
`robustness_table` are Tables 4 and 5 with 95 % t-intervals over seeds and the paper's values
(`PAPER_TABLE4`, `PAPER_TABLE5`) beside ours.

    from pipelines.experiments import EXPERIMENTS
    sections = [report_training(cards, reports / "training"),
                *[e.report(experiment_dir(root, e.name), reports / e.name) for e in EXPERIMENTS]]
    write_report(sections, reports, {"profile": "quick"})   # reports/report.md
"""

from pipelines.reports.document import Experiment, Section, write_report
from pipelines.reports.paper import PAPER_DECISION_TIME_MS, PAPER_TABLE4, PAPER_TABLE5
from pipelines.reports.tables import (TABLE4_METRICS, TABLE5_METRICS, method_table, robustness_table, seed_table,
                                      t_quantile_975)
from pipelines.reports.training import report_training

__all__ = ["Section", "Experiment", "report_training", "write_report", "method_table", "robustness_table",
           "seed_table", "t_quantile_975", "TABLE4_METRICS", "TABLE5_METRICS", "PAPER_TABLE4", "PAPER_TABLE5",
           "PAPER_DECISION_TIME_MS"]
