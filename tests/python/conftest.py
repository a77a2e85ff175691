"""What the tests under tests/python share: the one rule for a missing prerequisite."""

from __future__ import annotations

import os

import pytest


def skip_or_fail(reason: str) -> None:
    """Under CI=true (the test command installs what it can) a missing prerequisite fails the
    test with `reason`; elsewhere it prints "skipped: <reason>" and skips."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"a prerequisite is missing under CI=true: {reason}")
    print(f"skipped: {reason}")
    pytest.skip(reason)


@pytest.fixture(name="skip_or_fail")
def skip_or_fail_fixture():
    """`skip_or_fail` for a test that takes it as a fixture."""
    return skip_or_fail
