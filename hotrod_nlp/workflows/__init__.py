"""Workflows: the stages chained on one log, or on many.

- :mod:`hotrod_nlp.workflows.pipeline` -- every stage on one log (``Analysis``)
- :mod:`hotrod_nlp.workflows.batch`    -- the pipeline on every loop of a manifest, serially or on Dask

Depends on every layer below; never on :mod:`hotrod_nlp.report` or the CLI.
"""
