"""Shared fixtures.

The real Hot Rod log and the seed worksheet stay in ``../shared/`` (they come
from a public forum thread and are not part of this repository).  Tests that
need them use the ``hotrod_path`` / ``worksheet_path`` fixtures, which skip with
a reason when the folder is absent -- and fail instead when
``HOTROD_REQUIRE_SHARED=1`` is set, as ``.ci/run`` does, so CI can never pass by
skipping them.
"""

from __future__ import annotations

import os
from pathlib import Path

# Threaded BLAS on a shared 2-core machine makes the many small dense solves of the fits
# far slower, not faster; set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# Property tests draw the same examples on every run and machine, so CI never passes or fails by
# the draw; HYPOTHESIS_PROFILE=explore draws new ones (to look for failures by hand).
settings.register_profile("deterministic", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HOTROD_SHARED", REPO.parent / "shared"))


def _shared_file(relative: str) -> Path:
    path = SHARED / relative
    if not path.is_file():
        reason = f"{path} not found: the shared Hot Rod data lives outside the repository in ../shared/"
        if os.environ.get("HOTROD_REQUIRE_SHARED") == "1":
            pytest.fail(f"HOTROD_REQUIRE_SHARED=1 but {reason}")
        pytest.skip(reason)
    return path


@pytest.fixture(scope="session")
def hotrod_path() -> Path:
    """Path of ../shared/hotrod/Hotrod.txt (skip, or fail under HOTROD_REQUIRE_SHARED=1)."""
    return _shared_file("hotrod/Hotrod.txt")


@pytest.fixture(scope="session")
def worksheet_path() -> Path:
    return _shared_file("seed/hotrod_sysid_worksheet.txt")


@pytest.fixture(scope="session")
def hotrod_log(hotrod_path):
    from hotrod_nlp.io import read_log

    return read_log(hotrod_path)


@pytest.fixture
def rng():
    """A seeded generator: every random test is reproducible."""
    return np.random.default_rng(20041002)
