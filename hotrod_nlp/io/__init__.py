"""Where data enter and leave: trend logs in, result files out.

- :mod:`hotrod_nlp.io.data`    -- the ``Log`` type and the trend-log readers
- :mod:`hotrod_nlp.io.outputs` -- atomic output files that never overwrite an input; JSON values

Imports nothing from the other layers (only :mod:`hotrod_nlp.errors`).  The other
layers import the names below from ``hotrod_nlp.io``, never from its modules, so the
modules can be reorganised freely.
"""

from hotrod_nlp.io.data import (CV_ALIASES, JITTER_TOLERANCE, PV_ALIASES, SENTINELS, TIME_ALIASES, UNIFORM_TOLERANCE,
                                Log, log_from_arrays, read_log, read_log_segments, read_long_log, require_excitation,
                                require_rows)
from hotrod_nlp.io.outputs import register_input, same_file, to_jsonable, write_atomic

__all__ = ["Log", "read_log", "read_log_segments", "read_long_log", "log_from_arrays", "require_excitation",
           "require_rows", "TIME_ALIASES", "CV_ALIASES", "PV_ALIASES", "SENTINELS", "JITTER_TOLERANCE",
           "UNIFORM_TOLERANCE", "write_atomic", "register_input", "same_file", "to_jsonable"]
