"""The web HMI in a real browser: Debian's chromium, driven by Playwright, against a real bench.

One ``bench-server run`` (split mode) with Modbus and socketcand, so that the reference
automation can judge the unit a defect was injected into from the control page. The pages
load without a script error, go live, show values that change and equal the telemetry's,
a defect injected from the page reaches the bench and the automation's verdict, a control
request without the token is refused, and a WebSocket client that stops reading leaves the
others live and the server's memory as it was.

Each page is photographed at 1280x800 into ``BENCH_HMI_SCREENSHOTS`` (default: the test's
temporary folder); ``docs/images/hmi-*.png`` are made with
``BENCH_HMI_SCREENSHOTS=docs/images .venv/bin/pytest tests/hmi``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
import zmq

from bench_server.benchmarks.hmi_bench import stalled_client
from tests.helpers.hmi import HmiBench, hmi_bench
from tests.helpers.wait import wait_for

if TYPE_CHECKING:
    from collections.abc import Iterator

    from playwright.sync_api import Browser, Page

CHROMIUM = Path("/usr/bin/chromium")
#: as root, no sandbox; nothing from the network (this machine has none to offer)
ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--no-first-run", "--disable-sync", "--disable-quic",
]  # fmt: skip
PLAN = Path(__file__).resolve().parents[2] / "automation" / "plans" / "smoke.toml"


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[HmiBench]:
    with hmi_bench(tmp_path_factory.mktemp("hmi"), automation=True) as b:
        yield b


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    if not CHROMIUM.exists():
        pytest.skip(
            f"Debian's chromium is not installed ({CHROMIUM}): make test as root installs it"
        )
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = Path(os.environ.get("BENCH_HMI_SCREENSHOTS") or tmp_path_factory.mktemp("shots"))
    d.mkdir(parents=True, exist_ok=True)
    return d


class Tab:
    """One page and what its scripts reported (console errors, uncaught exceptions)."""

    def __init__(self, browser: Browser, url: str) -> None:
        self.page: Page = browser.new_page(viewport={"width": 1280, "height": 800})
        self.errors: list[str] = []
        self.page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))
        self.page.on(
            "console",
            lambda m: self.errors.append(f"console: {m.text}") if m.type == "error" else None,
        )
        self.page.goto(url)
        self.wait_text("#conn", "live")

    def wait_text(self, sel: str, text: str, timeout_ms: float = 10_000) -> None:
        self.page.wait_for_function(
            "([s, t]) => document.querySelector(s)?.textContent.trim() === t",
            arg=[sel, text], timeout=timeout_ms,
        )  # fmt: skip

    def text(self, sel: str) -> str:
        return (self.page.locator(sel).text_content() or "").strip()

    def close(self, expected: str | None = None) -> None:
        """Close; no script error but ``expected`` (chromium's line for a refused request)."""
        self.page.close()
        assert [e for e in self.errors if expected is None or expected not in e] == []


def test_the_overview_goes_live_and_its_values_change_within_1_s(
    bench: HmiBench, browser: Browser
) -> None:
    tab = Tab(browser, bench.url + "overview")
    k0, t0 = tab.text("#v-k"), tab.text("#simtime")
    for sel, before in (("#v-k", k0), ("#simtime", t0)):
        tab.page.wait_for_function(
            "([s, v]) => document.querySelector(s).textContent.trim() !== v",
            arg=[sel, before], timeout=1000,
        )  # fmt: skip
    assert tab.text("#v-gear") == "3"
    assert tab.text("#mode") == bench.status()["plc"]["mode"]
    tab.close()


def _telemetry(endpoint: str, seconds: float) -> dict[int, dict[str, Any]]:
    """The plant messages of the next ``seconds``, by cycle index."""
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"plant")
    sub.setsockopt(zmq.RCVTIMEO, 200)
    sub.connect(endpoint)
    out: dict[int, dict[str, Any]] = {}
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            try:
                msg = json.loads(sub.recv_multipart()[1])
            except zmq.Again:
                continue
            out[msg["index"]] = msg
    finally:
        sub.close(0)
    return out


def test_the_values_shown_equal_the_telemetry_of_their_cycle(
    bench: HmiBench, browser: Browser
) -> None:
    """During a 3->4 shift, when the values move: each shown value is the telemetry's of the
    same cycle (the HMI samples every 20th cycle, the telemetry every 10th), to the 0.01 shown.
    """
    tab = Tab(browser, bench.url + "overview")
    seen: list[dict[str, Any]] = []
    got: dict[int, dict[str, Any]] = {}
    listen = threading.Thread(target=lambda: got.update(_telemetry(bench.tele, 2.5)))
    listen.start()
    time.sleep(0.3)
    bench.request({"cmd": "set_param", "name": "gear", "value": "4"})
    try:
        end = time.monotonic() + 1.8
        while time.monotonic() < end:
            seen.append(tab.page.evaluate(
                "() => Object.fromEntries(['k', 'w_in', 'w_out', 't_out', 'p-K81', 'p-K27']"
                ".map(n => [n, document.querySelector('#v-' + n).textContent.trim()]))"
            ))  # fmt: skip
            time.sleep(0.05)
    finally:
        listen.join()
        bench.request({"cmd": "set_param", "name": "gear", "value": "3"})
    compared = 0
    for shown in seen:
        plant = got.get(int(shown["k"]))
        if plant is None:
            continue
        compared += 1
        for name, value in (("w_in", plant["w_in_rad_s"]), ("w_out", plant["w_out_rad_s"]),
                            ("t_out", plant["t_out_nm"]), ("p-K81", plant["pressures_bar"]["K81"]),
                            ("p-K27", plant["pressures_bar"]["K27"])):  # fmt: skip
            assert abs(float(shown[name]) - value) <= 0.005 + 1e-3, (name, shown, value)
    assert compared >= 10
    assert len({s["p-K27"] for s in seen}) > 3  # the shift moved the values shown
    tab.close()


def _confirm(tab: Tab, button: str, ok: bool = True) -> None:
    tab.page.click(button)
    dialog = tab.page.locator("dialog#confirm")
    dialog.wait_for(state="visible", timeout=2000)
    tab.page.click("#confirm-ok" if ok else "#confirm-cancel")
    dialog.wait_for(state="hidden", timeout=2000)


def _reply(tab: Tab, status: str) -> str:
    tab.page.wait_for_function(
        "s => document.querySelector('#reply').dataset.status === s", arg=status, timeout=5000
    )
    return tab.text("#reply")


def test_a_control_request_without_the_token_is_refused(bench: HmiBench, browser: Browser) -> None:
    tab = Tab(browser, bench.url + "control")
    before = bench.status()["hmi"]["control_requests"]
    tab.page.fill("#token", "")
    tab.page.evaluate("() => sessionStorage.clear()")
    _confirm(tab, "#btn-pause")
    assert "token" in _reply(tab, "403")
    assert bench.status()["state"] == "running"
    _confirm(tab, "#btn-pause", ok=False)  # cancelled: nothing is sent
    time.sleep(0.3)
    assert bench.status()["state"] == "running"
    assert bench.status()["hmi"]["control_requests"] == before + 1
    tab.close(expected="status of 403 (Forbidden)")


def _automation(bench: HmiBench, tmp: Path) -> dict[str, Any]:
    out = tmp / "verdict.json"
    subprocess.run(
        [sys.executable, "-m", "automation", "run", str(PLAN), "--only", "init,load_reversal",
         "--modbus-port", str(bench.modbus_port), "--can-port", str(bench.can_port),
         "--json", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    result: dict[str, Any] = json.loads(out.read_text())
    return result


def test_a_defect_injected_from_the_control_page_reaches_status_and_verdict(
    bench: HmiBench, browser: Browser, tmp_path: Path
) -> None:
    tab = Tab(browser, f"{bench.url}control?token={bench.token}")
    assert "token=" not in tab.page.url  # taken from the address, kept in the tab
    tab.page.select_option("#defect-kind", "weak_clutch")
    tab.page.select_option("#defect-element", "K81")
    tab.page.fill("#defect-value", "0.7")
    _confirm(tab, "#btn-inject")
    assert _reply(tab, "200").startswith("ok")
    assert bench.status()["uut"]["defects"] == [
        {"kind": "weak_clutch", "element": "K81", "factor": 0.7}
    ]
    overview = Tab(browser, bench.url + "overview")
    overview.page.wait_for_function(
        "() => document.querySelector('#defects').textContent.includes('weak_clutch')",
        timeout=3000,
    )
    overview.close()
    verdict = _automation(bench, tmp_path)
    assert verdict["passed"] is False
    failed = {p["name"] for p in verdict["procedures"] if not p["passed"]}
    assert failed == {"load_reversal"}
    _confirm(tab, "#btn-heal")
    assert _reply(tab, "200").startswith("ok")
    assert bench.status()["uut"]["defects"] == []
    tab.close()


def test_a_stalled_websocket_client_holds_no_more_memory_and_the_browser_stays_live(
    bench: HmiBench, browser: Browser
) -> None:
    """What the server holds for a client that stopped reading (its queue and its socket's
    write buffer) stays as it was while it drops what it cannot send; the browser goes on.

    (The endpoint process' RSS, and the cycle's overruns, with such a client are figures of
    ``bench hmi``: a test on this machine cannot tell a few hundred kilobytes from noise.)
    """
    tab = Tab(browser, bench.url + "overview")
    host, port = bench.url.split("/")[2].split(":")
    stalled = stalled_client(host, int(port))
    try:

        def jammed() -> dict[str, Any] | None:
            per = bench.status()["hmi"]["per_client"]
            return next((c for c in per if c["dropped"] > 0), None)

        assert wait_for(lambda: jammed() is not None, 10.0)
        time.sleep(0.5)
        first = jammed()
        time.sleep(5.0)
        last = jammed()
        assert first is not None
        assert last is not None
        assert last["sent"] == first["sent"]  # it took nothing more
        dropped = last["dropped"] - first["dropped"]
        assert dropped > 200  # ~56 messages a second
        biggest = 16 * 1024  # a status message is ~5 KiB, a timing batch ~2.5 KiB
        assert last["held_bytes"] <= first["held_bytes"] + biggest
        assert last["queued"] == first["queued"] == 100  # queue_messages, full
        k = tab.text("#v-k")  # the browser still gets every sample
        tab.page.wait_for_function(
            "v => document.querySelector('#v-k').textContent.trim() !== v", arg=k, timeout=1000
        )
    finally:
        stalled.close()
    tab.close()


def test_screenshots_of_every_page(bench: HmiBench, browser: Browser, shots: Path) -> None:
    """The four pages as a test engineer sees them during and after a 3->4 shift."""
    bench.request({"cmd": "reset", "gear": "3", "output_speed_rad_s": 100.0})
    tab = Tab(browser, bench.url + "overview")
    tab.page.select_option("#window", "10")
    time.sleep(3.0)
    shifts = bench.status()["hmi"]["shifts"]
    bench.request({"cmd": "set_param", "name": "gear", "value": "4"})
    assert wait_for(lambda: bench.status()["hmi"]["shifts"] > shifts, 10.0)
    time.sleep(2.0)
    tab.page.screenshot(path=str(shots / "hmi-overview.png"))
    tab.close()
    for page in ("timing", "control", "shift"):
        tab = Tab(browser, bench.url + page)
        time.sleep(3.0 if page == "timing" else 1.0)
        if page == "shift":
            assert tab.page.locator("#shift-none").is_hidden()
            assert tab.text("#shift-title").startswith("Shift 3→4 at t = ")
        tab.page.screenshot(path=str(shots / f"hmi-{page}.png"))
        tab.close()
    bench.request({"cmd": "set_param", "name": "gear", "value": "3"})
    assert {p.name for p in shots.glob("hmi-*.png")} >= {
        "hmi-overview.png",
        "hmi-timing.png",
        "hmi-control.png",
        "hmi-shift.png",
    }
