"""Black-box housekeeping: a module's shared emulator is ended right after the last test that uses it
(``mavlink_helpers.stop_after_last_use``, which says why)."""

from __future__ import annotations

import pytest
from mavlink_helpers import end_shared_fixtures_after, last_users


def pytest_collection_finish(session: pytest.Session) -> None:
    last_users.clear()
    for item in session.items:  # in the run's order: the last one seen is the last user
        module = item.getparent(pytest.Module)
        for name in getattr(item, "fixturenames", ()):
            last_users[(module.nodeid if module else "", name)] = item.nodeid


@pytest.fixture(autouse=True)
def _shared_emulators_stopped_after_their_last_test(request: pytest.FixtureRequest):
    yield
    end_shared_fixtures_after(request.node)
