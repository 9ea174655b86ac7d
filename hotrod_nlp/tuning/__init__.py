"""Tuning: closed-loop simulation, PID tuning by optimisation, PLC settings.

- :mod:`hotrod_nlp.tuning.closed_loop` -- the PID as PLCs run it, on an identified model
- :mod:`hotrod_nlp.tuning.tune`        -- lambda tuning with saturation and robustness constraints
- :mod:`hotrod_nlp.tuning.plc`         -- settings for RSLogix 500 PID and Logix PID / PIDE

Depends on :mod:`hotrod_nlp.ident` (models) and below.
"""
