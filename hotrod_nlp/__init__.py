"""hotrod_nlp: identify process models from PLC trend logs and tune PID loops.

``import hotrod_nlp`` is cheap: the sub-packages are imported when used, so a command pays only
for what it needs (cvxpy and matplotlib take seconds to import).

The package is in layers; each imports only from the layers before it
(``docs/architecture.md`` has the rules, the data flow and the recipes):

- :mod:`hotrod_nlp.errors`    -- the one-line errors every layer raises
- :mod:`hotrod_nlp.io`        -- trend logs in (``Log``, the readers), result files out
- :mod:`hotrod_nlp.ident`     -- models, the one integrator, the ARX fit and search, the multiple-shooting fit
- :mod:`hotrod_nlp.diagnosis` -- data checks, residual tests, the registry of causes, the diagnosis
- :mod:`hotrod_nlp.tuning`    -- closed-loop simulation, PID tuning over lambda, PLC settings
- :mod:`hotrod_nlp.workflows` -- the seed worksheet, the pipeline on one log, the plant-wide batch
- :mod:`hotrod_nlp.report`    -- HTML / markdown reports with figures
- :mod:`hotrod_nlp.cli`       -- the ``hotrod`` command (one module per subcommand in ``commands``)

The virtual hot rod that ``hotrod demo`` runs on, and every generated problem with its ground
truth, live beside the package in ``problems``.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
