"""Reports: the analysis of one log as an HTML or markdown document with figures.

- :mod:`hotrod_nlp.report.writer` -- figures, tables and the HTML / markdown document

The public names are re-exported here (``from hotrod_nlp.report import write_report``).
"""

from hotrod_nlp.report.writer import (DPI, FIGURE_SIZES, SECTIONS, Figure, Report, check_output, make_figures,
                                      validation_split, write_report)

__all__ = ["SECTIONS", "FIGURE_SIZES", "DPI", "Figure", "Report", "make_figures", "write_report", "check_output",
           "validation_split"]
