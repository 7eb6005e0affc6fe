"""Test session set-up: one Taichi runtime in float64 for the whole suite.

Re-initialising Taichi (another precision) drops every compiled kernel, so all test modules share this one.
"""
import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import taichi_swim  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def taichi_float64():
    taichi_swim.init(precision="float64")
