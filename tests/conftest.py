"""Suite-wide settings: nothing the tests run writes into the real HOME."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _planner_cache_outside_home(tmp_path_factory: pytest.TempPathFactory) -> None:
    # The planner caches its compiled derivative code; in tests it lives in a temporary folder,
    # shared by the whole session (and the solver's worker processes) so each shape compiles once.
    os.environ.setdefault("ODIN_PLANNER_CACHE", str(tmp_path_factory.mktemp("planner-cache")))
    os.environ.setdefault("MPLBACKEND", "Agg")
