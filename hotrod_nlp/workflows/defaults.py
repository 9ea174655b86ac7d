"""The workflows' shared defaults, in a module light enough for any command to import.

``hotrod diagnose`` needs the default initial state and nothing else of the pipeline, which imports
the whole tuning stack (0.7 s of start-up, scipy.optimize included; issue 13, ``python -X importtime``).
"""

from __future__ import annotations

import inspect

__all__ = ["DEFAULT_IC", "accepts"]

#: The initial state of every fit unless the caller chooses another (``--ic``, a manifest entry's
#: ``ic``): the record starts at steady state at its first CV (the Hot Rod's outputs are those of
#: this default).
DEFAULT_IC = "steady"


def accepts(func, name) -> bool:
    """Whether ``func`` takes the keyword ``name`` (a stage of another layer that may not have it yet)."""
    try:
        return name in inspect.signature(func).parameters
    except (TypeError, ValueError):
        return False
