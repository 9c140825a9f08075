"""Shared fixtures of the calibration tests: one synthetic recording set per session."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pytest

from bench_server.fit import SEED, synthetic

if TYPE_CHECKING:
    from pathlib import Path


@pytest.fixture(scope="session")
def synthetic_set(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The documented seed's recordings, spec and truth (``bench_server.fit.synthetic``)."""
    out = tmp_path_factory.mktemp("synthetic")
    return out, synthetic.make(out, SEED)
