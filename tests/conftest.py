"""Shared pytest fixtures and markers.

A test that needs a CUDA device carries the registered ``gpu`` marker: ``@pytest.mark.gpu`` on the test, or
``pytest.param("cuda", marks=pytest.mark.gpu)`` for one case of a parametrised test. Where no CUDA device is
present, :func:`pytest_collection_modifyitems` skips those tests with a reason.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip the tests marked ``gpu`` when no CUDA device is available."""
    gpu_items = [item for item in items if item.get_closest_marker("gpu") is not None]
    if gpu_items and not torch.cuda.is_available():
        skip = pytest.mark.skip(reason="needs a CUDA device")
        for item in gpu_items:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def realdata() -> Path:
    """Root of ``../shared/realdata``; tests that need it are skipped (with a reason) where it is absent."""
    if not (REALDATA / "scenes.json").is_file():
        pytest.skip(f"real stereo pairs not found at {REALDATA} (only present in the development checkout)")
    return REALDATA
