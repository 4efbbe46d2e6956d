"""Test configuration: ``tests/`` on the path (for ``helpers``) and the shared-plan guard."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from helpers import changed_cached_plans  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _cached_plans_unchanged():
    """Fail the session if a test changed a plan shared through ``helpers.cached_plan``."""
    yield
    changed = changed_cached_plans()
    assert not changed, f"a test modified shared cached plans: {changed}"
