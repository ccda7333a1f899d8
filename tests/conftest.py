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


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> object:
    # Where SocketCAN is promised (python -m tests.vcan_vm sets ODIN_VCAN_REQUIRED=1: in the guest,
    # or on a host with vcan0), a vcan test that skips has found no bus: that is a failure.
    outcome = yield
    report = outcome.get_result()
    if (report.skipped and os.environ.get("ODIN_VCAN_REQUIRED") == "1"
            and item.get_closest_marker("vcan") is not None and not hasattr(report, "wasxfail")):
        report.outcome = "failed"
        report.longrepr = f"vcan test skipped where SocketCAN is required: {report.longrepr}"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # pytest-xdist's --dist loadgroup (README, "Tests"): the tests that share a module-scoped fixture
    # (one SITL run flown for a whole file) go to one worker, or each worker would fly it again;
    # every other test goes to whichever worker is free.
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        defs = info.name2fixturedefs.values() if info is not None else ()
        if any(d.scope == "module" for chain in defs for d in chain):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__ if item.module else item.nodeid))
