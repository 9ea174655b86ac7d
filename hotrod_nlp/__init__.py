"""hotrod_nlp: identify process models from PLC trend logs and tune PID loops.

Submodules are imported lazily: ``import hotrod_nlp`` is cheap, and a command
pays only for what it uses (cvxpy and matplotlib take seconds to import).

Modules, one concept each:

- :mod:`hotrod_nlp.io.data`      -- reading and checking trend logs
- :mod:`hotrod_nlp.ident.arx`       -- the seed worksheet's ARX least squares, automated
- :mod:`hotrod_nlp.ident.models`    -- declarative continuous-time process models
- :mod:`hotrod_nlp.ident.shooting`  -- multiple-shooting transcription fitted by IPOPT
- :mod:`hotrod_nlp.diagnosis.diagnose`  -- residual tests, candidate extensions, named causes
- :mod:`hotrod_nlp.tuning.tune`      -- PID tuning by optimisation over lambda
- :mod:`hotrod_nlp.tuning.plc`       -- PID settings for PLC instructions
- :mod:`problems.plant`     -- the virtual hot rod used by ``hotrod demo``
- :mod:`hotrod_nlp.report`    -- HTML / markdown reports with figures
- :mod:`hotrod_nlp.cli`       -- the ``hotrod`` command
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
