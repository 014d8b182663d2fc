"""Shared fixtures: Taichi is initialised once per test session on the CPU backend."""
import pytest

from taichi_thorax.solver import init_taichi


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    """ti.init for the whole suite (the only place tests call it)."""
    return init_taichi("cpu")
