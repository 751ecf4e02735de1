"""The one way tests find the real third-party recordings (never copied into the project)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

_DEFAULT = Path(__file__).resolve().parent.parent.parent / "shared" / "data"


def data_root() -> Path:
    """``$POTHOLE_TEST_DATA`` or ``../shared/data`` beside the checkout."""
    return Path(os.environ.get("POTHOLE_TEST_DATA", str(_DEFAULT)))


def test_data(*parts: str) -> Path:
    """Path to a file or folder of the recordings; skips the test with a clear reason when absent."""
    path = data_root().joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real test data not found: {path} (set POTHOLE_TEST_DATA to the shared/data folder)")
    return path


test_data.__test__ = False  # type: ignore[attr-defined]
