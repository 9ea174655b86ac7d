"""Diagnosis: what the fitted model gets wrong, and the physical cause.

- :mod:`hotrod_nlp.diagnosis.checks`     -- data checks on a log
- :mod:`hotrod_nlp.diagnosis.residuals`  -- residual tests on the simulation error
- :mod:`hotrod_nlp.diagnosis.extensions` -- the extension model of each cause
- :mod:`hotrod_nlp.diagnosis.diagnose`   -- ranking, fitting and validating the candidate causes

Depends on :mod:`hotrod_nlp.io` and :mod:`hotrod_nlp.ident`.
"""
