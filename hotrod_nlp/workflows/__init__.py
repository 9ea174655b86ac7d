"""Workflows: the stages chained on one log, or on many.

- :mod:`hotrod_nlp.workflows.pipeline`  -- every stage on one log (``Analysis``)
- :mod:`hotrod_nlp.workflows.manifest`  -- the loops of a batch, read from a CSV or TOML manifest
- :mod:`hotrod_nlp.workflows.loop`      -- one loop: the pipeline on it and its result document
- :mod:`hotrod_nlp.workflows.attention` -- what a loop's result needs (level, label, reasons)
- :mod:`hotrod_nlp.workflows.summary`   -- every loop ranked, as summary.csv and summary.html
- :mod:`hotrod_nlp.workflows.batch`     -- the runner: every loop of a manifest, serially or on Dask
- :mod:`hotrod_nlp.workflows.filling`   -- the share of a log its gap filling invented, and the refusal over 25 %

Depends on every layer below; never on :mod:`hotrod_nlp.report` or the CLI.
"""
