"""Shared fixtures for the core tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion_core import state
from companion_core.clock import SimClock
from companion_core.emulation import EmulatedBus

_SESSION_RUNTIME = pytest.StashKey[str]()
"""The runtime directory of the whole session (removed at its end)."""


@pytest.fixture
def clock() -> SimClock:
    return SimClock()


@pytest.fixture
def bus(clock: SimClock) -> EmulatedBus:
    return EmulatedBus(number=1, clock=clock)


@pytest.fixture(autouse=True)
def _sensor_state_in_tmp(tmp_path_factory: pytest.TempPathFactory,
                         monkeypatch: pytest.MonkeyPatch) -> Path:
    """Sensor state (a CCS811's baseline) goes to a fresh directory, never the machine's."""
    directory = tmp_path_factory.mktemp("state")
    monkeypatch.setattr(state, "default_state_directory", lambda: directory)
    return directory


@pytest.fixture(autouse=True)
def _private_status_file(tmp_path_factory: pytest.TempPathFactory,
                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Every `companion log` a test runs (in process or as a child) publishes its status to a
    runtime directory of its own, never to /run/companion or the user's."""
    monkeypatch.setenv("RUNTIME_DIRECTORY", str(tmp_path_factory.mktemp("run")))


def pytest_configure(config: pytest.Config) -> None:
    # for the processes session fixtures start before any test's own directory exists
    import os
    import tempfile

    os.environ["RUNTIME_DIRECTORY"] = tempfile.mkdtemp(prefix="companion-test-run-")
    config.stash[_SESSION_RUNTIME] = os.environ["RUNTIME_DIRECTORY"]


def pytest_unconfigure(config: pytest.Config) -> None:
    import shutil

    directory = config.stash.get(_SESSION_RUNTIME, None)
    if directory is not None:  # nothing of the session's left in /tmp
        shutil.rmtree(directory, ignore_errors=True)
