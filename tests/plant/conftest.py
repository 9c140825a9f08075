from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench_server.config import load_config
from bench_server.config.plant import load_bench_params
from tests.helpers import scopes
from tests.helpers.configs import PAPER

if TYPE_CHECKING:
    from bench_server.plant.bench import BenchParams


@pytest.fixture(scope=scopes.session)
def bench_params() -> BenchParams:
    """The paper's ideal bench (the tests of the paper's models)."""
    return load_bench_params(load_config(PAPER), PAPER)


@pytest.fixture(scope=scopes.session)
def real_params() -> BenchParams:
    """The default bench: every non-ideal effect on."""
    return load_bench_params(load_config())
