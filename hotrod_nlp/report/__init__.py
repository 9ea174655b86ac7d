"""Reports: the analysis of one log as an HTML or markdown document with figures.

- :mod:`hotrod_nlp.report.sections`   -- the section ids and titles, the overview, the "not available" notes
- :mod:`hotrod_nlp.report.canvas`     -- the Figure record, fixed sizes and colours, the Agg canvas
- :mod:`hotrod_nlp.report.formatting` -- the log's units, axis labels, numbers in cells
- :mod:`hotrod_nlp.report.evidence`   -- each residual finding's evidence plot and the statistics it recomputes
- :mod:`hotrod_nlp.report.figures`    -- the data/model, residual, validation and closed-loop figures
- :mod:`hotrod_nlp.report.tables`     -- parameters, candidates, PID and PLC tables
- :mod:`hotrod_nlp.report.render`     -- the HTML and markdown documents
- :mod:`hotrod_nlp.report.writer`     -- check_output and write_report: the files in a folder

The public names are re-exported here (``from hotrod_nlp.report import write_report``).
It reads a :class:`hotrod_nlp.workflows.pipeline.Analysis`; it never imports the CLI.
"""

from hotrod_nlp.report.canvas import DPI, FIGURE_SIZES, Figure
from hotrod_nlp.report.figures import make_figures, validation_split
from hotrod_nlp.report.sections import SECTIONS
from hotrod_nlp.report.writer import Report, check_output, write_report

__all__ = ["SECTIONS", "FIGURE_SIZES", "DPI", "Figure", "Report", "make_figures", "write_report", "check_output",
           "validation_split"]
