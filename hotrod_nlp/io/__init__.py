"""Where data enter and leave: trend logs in, result files out.

- :mod:`hotrod_nlp.io.log`       -- the immutable ``Log``, ``log_from_arrays`` and the guards for the fit
- :mod:`hotrod_nlp.io.readers`   -- the registry of file formats; ``read_log``, ``read_log_segments``, ``read_long_log``
- :mod:`hotrod_nlp.io.wide`      -- tables with one row per sample (CSV/TSV..., the RSView export)
- :mod:`hotrod_nlp.io.long`      -- long (tag, time, value) exports pivoted by tag (FactoryTalk TagName, Value)
- :mod:`hotrod_nlp.io.xlsx`      -- Excel workbooks as tables (openpyxl, imported only when one is read)
- :mod:`hotrod_nlp.io.dropouts`  -- PV dropouts (0 or a sentinel far outside the neighbours), masked as gaps
- :mod:`hotrod_nlp.io.options`   -- the reading options and their check
- :mod:`hotrod_nlp.io.table`     -- a file as a table of cell strings (encoding, separator, decimal mark, header)
- :mod:`hotrod_nlp.io.cells`     -- cells to numbers, and the bad-cell messages
- :mod:`hotrod_nlp.io.columns`   -- column choice by name, index or alias; units in column names
- :mod:`hotrod_nlp.io.timeparse` -- time cells to seconds: numbers, clock times, dates, date-times
- :mod:`hotrod_nlp.io.gaps`      -- the uniform grid, jitter, gaps, sentinels, segments, resampling (PV not interpolated)
- :mod:`hotrod_nlp.io.units`     -- the one time-unit table
- :mod:`hotrod_nlp.io.outputs`   -- atomic output files that never overwrite the inputs the caller names; JSON values
- :mod:`hotrod_nlp.io.streams`   -- solvers' stdout sent to stderr; numeric RuntimeWarnings counted as one line
- :mod:`hotrod_nlp.io.sample_stats` -- ``numpy.median`` and ``numpy.unique`` without importing ``numpy.ma``

Imports nothing from the other layers (only :mod:`hotrod_nlp.errors`).  The other
layers import the names below from ``hotrod_nlp.io``, never from its modules, so the
modules can be reorganised freely.
"""

from hotrod_nlp.io.columns import CV_ALIASES, PV_ALIASES, SP_ALIASES, TIME_ALIASES
from hotrod_nlp.io.dropouts import DROPOUT_VALUES, find_dropouts
from hotrod_nlp.io.gaps import JITTER_TOLERANCE, SENTINELS
from hotrod_nlp.io.log import UNIFORM_TOLERANCE, Log, log_from_arrays, require_excitation, require_rows
from hotrod_nlp.io.outputs import (ProtectedFiles, check_output_dir, output_lock, same_file, staged_files, to_jsonable,
                                   write_atomic)
from hotrod_nlp.io.readers import read_log, read_log_segments, read_long_log
from hotrod_nlp.io.sample_stats import median, unique
from hotrod_nlp.io.streams import numeric_warnings_counted, solver_output_to_stderr

__all__ = ["Log", "read_log", "read_log_segments", "read_long_log", "log_from_arrays", "require_excitation",
           "require_rows", "TIME_ALIASES", "CV_ALIASES", "PV_ALIASES", "SP_ALIASES", "SENTINELS", "DROPOUT_VALUES",
           "find_dropouts", "JITTER_TOLERANCE",
           "UNIFORM_TOLERANCE", "write_atomic", "ProtectedFiles", "same_file", "to_jsonable", "check_output_dir",
           "output_lock", "staged_files", "solver_output_to_stderr", "numeric_warnings_counted", "median", "unique"]
