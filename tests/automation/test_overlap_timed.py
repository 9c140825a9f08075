"""The automation-timed overlap upshift against ``bench-server run``, over the protocols only.

``overlap_upshift_timed`` commands the pressures in the EOL_Cmd frames and sleeps tau itself
(docs/automation.md). At the plan's tau (250 ms) the good unit passes every step, and the
realised tau -- between the two command frames' sending -- is the plan's within its
tolerance; at 400 ms the off-going element is torn loose under load (the paper's strain) and
the shift fails on its tie-up time alone, as the routine's does.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pytest

from automation.matrix import Server
from tests.helpers.shift_plan import run_shift

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

STEPS = [
    "oil temperature before the shift", "3->4 tau {tau} ms (automation-timed) synchronised",
    "synchronisation time", "output torque dip", "output torque peak", "off-going tie-up time",
    "realised tau",
]  # fmt: skip


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("timed"))
    yield s
    s.stop()


def run(server: Server, tmp: Path, tau: int) -> dict[str, Any]:
    shift = run_shift(server, tmp, "overlap_upshift_timed", tau)
    assert [s["name"] for s in shift["steps"]] == [n.format(tau=tau) for n in STEPS]
    return {s["name"]: s for s in shift["steps"]} | {"passed": shift["passed"]}


def test_the_plans_tau_passes_with_the_tau_it_realised(server: Server, tmp_path: Path) -> None:
    steps = run(server, tmp_path, 250)
    assert steps["passed"] is True
    tau = steps["realised tau"]
    assert (tau["low"], tau["high"], tau["unit"]) == (230.0, 270.0, "ms")
    assert tau["message"].startswith("K27 frame -> K81 frame sent (monotonic); the sleep took ")
    # the routine's limits, taken over where the plan gives none
    assert steps["synchronisation time"]["low"] == 100.0
    assert steps["synchronisation time"]["high"] == 700.0
    assert steps["off-going tie-up time"]["high"] == 8.0
    # within the limit, not zero: a command frame that waits for a busy machine's scheduler
    # lengthens the tau the plant sees beyond the one the automation sent (seen: 2.97 ms)
    tie_up = steps["off-going tie-up time"]
    assert tie_up["passed"] is True
    assert 0.0 <= tie_up["value"] <= 8.0


def test_a_long_tau_fails_on_the_tie_up_alone(server: Server, tmp_path: Path) -> None:
    steps = run(server, tmp_path, 400)
    assert steps.pop("passed") is False
    assert {n for n, s in steps.items() if not s["passed"]} == {"off-going tie-up time"}
    assert steps["off-going tie-up time"]["value"] > 8.0
