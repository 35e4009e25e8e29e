"""Shared fixtures: hardware tests are skipped unless GLH_HARDWARE=1."""

import os

import pytest


def pytest_collection_modifyitems(config, items):
    if os.environ.get("GLH_HARDWARE") == "1":
        return
    skip = pytest.mark.skip(reason="needs real hardware (set GLH_HARDWARE=1)")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)
