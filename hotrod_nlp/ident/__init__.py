"""Identification: process models and the fits that estimate them from a log.

- :mod:`hotrod_nlp.ident.models`    -- declarative continuous-time models
- :mod:`hotrod_nlp.ident.separable` -- exact element-assembled NLP derivatives
- :mod:`hotrod_nlp.ident.shooting`  -- the multiple-shooting fit (IPOPT)
- :mod:`hotrod_nlp.ident.arx`       -- the worksheet's ARX least squares and the T/d search

Depends on :mod:`hotrod_nlp.io` only.
"""
