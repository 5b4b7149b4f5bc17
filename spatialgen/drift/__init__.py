"""How often to renormalize: the drift of chains of compositions (issue 13)::

run_study(config) -> Study          the chains, the policy table, the growth rates
render_markdown(study) -> str       the report's section (verdicts and counts only)
write_plot(study, path)             defect against steps, log-log (.svg, or .png)
main(argv) -> int                   the command ``spatialgen drift``
"""

from spatialgen.drift.cli import main
from spatialgen.drift.render import render_markdown, render_measured, write_plot
from spatialgen.drift.study import QUICK, Policy, Series, Study, StudyConfig, run_study

__all__ = [
    "QUICK", "Policy", "Series", "Study", "StudyConfig", "main", "render_markdown",
    "render_measured", "run_study", "write_plot",
]  # fmt: skip
