"""The real-time options of ``bench-server run``: reported at start-up, and really in effect.

Each option is given to a real server (a subprocess: SCHED_FIFO, affinity and mlockall are not
to be left on the test process).  The start-up report must say what took effect, and the
kernel's view of the running process (``/proc/<pid>``, ``sched_getscheduler``,
``sched_getaffinity``) must agree with it.  Missing privileges are produced for real: the
server under ``setpriv`` without capabilities, the API as user ``nobody``.  Bad values are
configuration errors: one line naming the option and exit code 2.
"""

from __future__ import annotations

import asyncio
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
import zmq

from bench_server.app import run_server
from bench_server.config import load_config
from bench_server.config.plant import load_bench_params

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

ROOT = Path(__file__).resolve().parents[2]
DEADLINE_S = 120.0  # generous: only a hung server reaches it
DMA_OFF = "--no-dma-latency or runtime.realtime.cpu_dma_latency = false turns it off"
#: the default: held where /dev/cpu_dma_latency may be written, else refused with the reason
DMA_DEFAULT = (
    f"yes held at 0 us (deep C-states off while running; {DMA_OFF})"
    if os.access("/dev/cpu_dma_latency", os.W_OK)
    else "no  failed: Permission denied; needs write access to /dev/cpu_dma_latency (root); "
    + DMA_OFF
    if os.path.exists("/dev/cpu_dma_latency")
    else f"no  failed: No such file or directory; {DMA_OFF}"
)
REPORTED = ("sched_fifo", "cpu_affinity", "mlock", "timer_slack", "cpu_dma_latency")
as_root = pytest.mark.skipif(os.geteuid() != 0, reason="not root: the options need privileges")


def _argv(tmp_path: Path, *options: str) -> list[str]:
    return [
        sys.executable, "-m", "bench_server", "run", "--timing-log", str(tmp_path / "t.bstl"),
        "--telemetry", "tcp://127.0.0.1:*", "--control", "tcp://127.0.0.1:*",
        "--no-modbus", "--no-opcua", "--socketcand-port", "0", *options,
    ]  # fmt: skip


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[str]]]:
    """Start ``bench-server run`` with options; never leave one behind."""
    procs: list[subprocess.Popen[str]] = []

    def start(*options: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            _argv(tmp_path, *options),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        )  # fmt: skip
        procs.append(proc)
        return proc

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(10)


def _report(proc: subprocess.Popen[str]) -> dict[str, str]:
    """The start-up report, ``{option: "yes|no  detail"}``, read up to its ``control`` line."""
    assert proc.stderr is not None
    out: dict[str, str] = {}
    deadline = time.monotonic() + DEADLINE_S
    while "control" not in out and time.monotonic() < deadline:
        line = proc.stderr.readline()
        assert line, f"the server ended before its report (exit {proc.wait(10)}): {out}"
        if line.startswith("bench-server:   "):
            name, rest = line[len("bench-server:   ") :].rstrip("\n").split(" ", 1)
            out[name] = rest.lstrip()
    return out


def _stop(proc: subprocess.Popen[str], control: str) -> tuple[str, str]:
    """Stop the server by its control socket; return its stdout and the rest of its stderr."""
    req = zmq.Context.instance().socket(zmq.REQ)
    req.setsockopt(zmq.LINGER, 0)
    req.setsockopt(zmq.RCVTIMEO, int(DEADLINE_S * 1000))
    req.connect(control)
    try:
        req.send_json({"cmd": "stop"})
        assert req.recv_json()["ok"] is True
    finally:
        req.close(0)
    out, err = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 0, err
    assert out.startswith("bench-server: stopped after")
    return out, err


def _proc_status(pid: int, key: str) -> str:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{key}:"):
            return line.split(":", 1)[1].strip()
    raise AssertionError(f"no {key} in /proc/{pid}/status")


def _holds(pid: int, path: str) -> bool:
    fds = Path(f"/proc/{pid}/fd")
    return any(os.readlink(fd) == path for fd in fds.iterdir() if fd.is_symlink())


@pytest.mark.parametrize(
    ("options", "loop"),
    [((), "uvloop"), (("--loop", "uvloop"), "uvloop"), (("--loop", "asyncio"), "asyncio")],
)
def test_defaults_only_dma_latency_held_and_the_event_loop(
    server: Callable[..., subprocess.Popen[str]], options: tuple[str, ...], loop: str
) -> None:
    proc = server("--duration", "0.2", *options)
    rep = _report(proc)
    assert {k: rep[k] for k in (*REPORTED, "spin_margin", "event_loop")} == {
        "sched_fifo": "no  off (SCHED_OTHER)",
        "cpu_affinity": "no  off",
        "mlock": "no  off",
        "timer_slack": "no  off (kernel default 50 us)",
        "cpu_dma_latency": DMA_DEFAULT,
        "spin_margin": "no  off",
        "event_loop": f"yes {loop}",
    }
    out, err = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 0, err
    assert "stopped after 200 cycles" in out


def test_the_endpoints_keep_off_the_cycle_s_cpu_unless_no_own_cpu(
    server: Callable[..., subprocess.Popen[str]],
) -> None:
    allowed = sorted(os.sched_getaffinity(0))
    proc = server("--duration", "0.2")
    if len(allowed) >= 2:
        assert f"off CPU {allowed[-1]} (kept for the cycle" in _processes_line(proc)
    proc.communicate(timeout=DEADLINE_S)
    proc = server("--duration", "0.2", "--no-own-cpu")
    assert "off CPU" not in _processes_line(proc)
    proc.communicate(timeout=DEADLINE_S)


def _processes_line(proc: subprocess.Popen[str]) -> str:
    """The start-up report's ``processes`` line (after every endpoint's)."""
    assert proc.stderr is not None
    for line in iter(proc.stderr.readline, ""):
        if line.startswith("bench-server:   processes"):
            return line
    raise AssertionError("no processes line in the start-up report")
    _out, err = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 0, err


def test_no_dma_latency_turns_the_default_hold_off(
    server: Callable[..., subprocess.Popen[str]],
) -> None:
    proc = server("--duration", "0.2", "--no-dma-latency")
    assert _report(proc)["cpu_dma_latency"] == "no  off (--dma-latency holds it at 0)"
    out, err = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 0, err
    assert "stopped after 200 cycles" in out


@pytest.mark.parametrize("loop", ["uvloop", "asyncio"])
def test_the_loop_option_picks_the_loop_the_server_runs_on(tmp_path: Path, loop: str) -> None:
    import uvloop

    cfg = load_config(
        None,
        {
            "runtime.realtime.event_loop": (loop, "--loop"),
            "telemetry.enabled": (False, "test"),
            "control.enabled": (False, "test"),
            "can.enabled": (False, "test"),
            "modbus.enabled": (False, "test"),
            "opcua.enabled": (False, "test"),
        },
    )
    seen: list[tuple[asyncio.AbstractEventLoop, dict[str, Any]]] = []
    result = run_server(
        cfg,
        load_bench_params(cfg),
        None,
        0.01,
        lambda options: seen.append((asyncio.get_running_loop(), options)),
    )
    assert result.exit_code == 0, result.error
    running, options = seen[0]  # the report is given from inside the running loop
    assert isinstance(running, uvloop.Loop) is (loop == "uvloop")
    assert options["event_loop"] == {"effective": True, "detail": loop}


@as_root
def test_privileged_options_take_effect(
    tmp_path: Path, server: Callable[..., subprocess.Popen[str]]
) -> None:
    cpu = min(os.sched_getaffinity(0))
    slack = _fifo_slack_ns()  # 0 where the kernel gives SCHED_FIFO tasks no slack (6.x)
    proc = server(
        "--fifo", "10", "--cpus", str(cpu), "--mlock", "--dma-latency", "--spin-margin-us", "50",
        "--timer-slack-ns", "1",
    )  # fmt: skip
    rep = _report(proc)
    assert {k: rep[k] for k in (*REPORTED, "spin_margin")} == {
        "sched_fifo": "yes SCHED_FIFO set",
        "cpu_affinity": f"yes pinned to [{cpu}]",
        "mlock": "yes all pages locked",
        "timer_slack": "yes 1 ns" if slack == 1 else f"yes {slack} ns in effect (requested 1 ns)",
        "cpu_dma_latency": f"yes held at 0 us (deep C-states off while running; {DMA_OFF})",
        "spin_margin": "yes busy-wait before deadlines",
    }
    pid = proc.pid  # what the kernel says about the running server
    assert os.sched_getscheduler(pid) == os.SCHED_FIFO
    assert os.sched_getparam(pid).sched_priority == 10
    assert os.sched_getaffinity(pid) == {cpu}
    assert int(_proc_status(pid, "VmLck").split()[0]) > 0
    assert int(Path(f"/proc/{pid}/timerslack_ns").read_text()) == slack
    assert _holds(pid, "/dev/cpu_dma_latency")
    with open("/dev/cpu_dma_latency", "rb") as f:  # the PM QoS request in force: 0 us
        assert int.from_bytes(f.read(4), "little") == 0
    _stop(proc, rep["control"].split()[-1])


def _fifo_slack_ns() -> int:
    """Timer slack the kernel keeps for a SCHED_FIFO task asking for 1 ns (in a child)."""
    code = (
        "import ctypes, os; libc = ctypes.CDLL(None, use_errno=True);"
        "os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1));"
        "libc.prctl(29, ctypes.c_ulong(1), 0, 0, 0); print(libc.prctl(30, 0, 0, 0, 0))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout)


def test_timer_slack_without_fifo_and_the_spin_margin_ignored(
    tmp_path: Path, server: Callable[..., subprocess.Popen[str]]
) -> None:
    proc = server("--timer-slack-ns", "1", "--spin-margin-us", "50")
    rep = _report(proc)
    assert rep["sched_fifo"] == "no  off (SCHED_OTHER)"
    assert rep["timer_slack"] == "yes 1 ns"
    assert (
        rep["spin_margin"]
        == "no  ignored: only safe under SCHED_FIFO (a spinning task can be preempted)"
    )
    assert int(Path(f"/proc/{proc.pid}/timerslack_ns").read_text()) == 1
    assert os.sched_getscheduler(proc.pid) == os.SCHED_OTHER
    _stop(proc, rep["control"].split()[-1])


def test_a_cpu_that_does_not_exist_is_refused_and_the_server_runs_on(
    tmp_path: Path, server: Callable[..., subprocess.Popen[str]]
) -> None:
    allowed = sorted(os.sched_getaffinity(0))
    cpu = (os.cpu_count() or 1) + 100
    proc = server("--cpus", str(cpu))
    rep = _report(proc)
    assert rep["cpu_affinity"] == (
        f"no  failed: no CPU of [{cpu}] is available to this process (allowed: {allowed})"
    )
    assert os.sched_getaffinity(proc.pid) == set(allowed)  # left as it was
    _stop(proc, rep["control"].split()[-1])


def _no_rt_limits() -> None:
    """In the child before exec: no RLIMIT_RTPRIO and no RLIMIT_MEMLOCK to fall back on."""
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))


@as_root
def test_without_capabilities_fifo_and_mlock_are_refused_clearly(
    tmp_path: Path, server: Callable[..., subprocess.Popen[str]]
) -> None:
    """Root without capabilities (``setpriv``), no rlimits: the server says no, and runs."""
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("not installed: setpriv (util-linux)")
    argv = _argv(tmp_path, "--duration", "0.2", "--fifo", "10", "--mlock", "--spin-margin-us", "50")
    proc = subprocess.run(
        [setpriv, "--bounding-set=-all", "--inh-caps=-all", "--", *argv],
        capture_output=True, text=True, cwd=tmp_path, preexec_fn=_no_rt_limits,
        timeout=DEADLINE_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert (
        "bench-server:   sched_fifo       no  not permitted: Operation not permitted; needs root "
        "(CAP_SYS_NICE) or RLIMIT_RTPRIO >= 10" in lines
    )
    assert (
        "bench-server:   mlock            no  failed: Operation not permitted; needs root "
        "(CAP_IPC_LOCK) or RLIMIT_MEMLOCK above the process size (now 0 kB)" in lines
    )
    assert (
        "bench-server:   spin_margin      no  ignored: only safe under SCHED_FIFO "
        "(a spinning task can be preempted)" in lines
    )
    assert "stopped after 200 cycles" in proc.stdout


@as_root
def test_as_nobody_every_privileged_option_is_refused_clearly() -> None:
    """The API as an unprivileged user: each refusal names what is missing; nothing raises."""
    python = shutil.which("python3", path="/usr/bin:/bin")
    if python is None:
        pytest.skip("not installed: a system python3 that user nobody may run")
    code = (
        "import json; from bench_server.runtime import realtime as rt;"
        "a = rt.apply(rt.RealtimeOptions(fifo_priority=10, mlock=True, cpu_dma_latency=True,"
        " spin_margin_ns=50_000)); print(json.dumps(a.as_dict())); a.close()"
    )

    def nobody() -> None:
        _no_rt_limits()
        os.setgroups([])
        os.setgid(65534)
        os.setuid(65534)

    # the module alone (stdlib only), where nobody may read it: a checkout can be private
    import tempfile

    with tempfile.TemporaryDirectory(dir="/tmp") as tmp:
        os.chmod(tmp, 0o755)
        for rel in ("__init__.py", "runtime/__init__.py", "runtime/realtime.py"):
            dst = Path(tmp, "bench_server", rel)
            dst.parent.mkdir(mode=0o755, exist_ok=True)
            shutil.copyfile(ROOT / "bench_server" / rel, dst)
            os.chmod(dst, 0o644)
        proc = subprocess.run(
            [python, "-c", code],
            capture_output=True, text=True, cwd="/", preexec_fn=nobody, timeout=DEADLINE_S,
            env={"PYTHONPATH": tmp, "PATH": "/usr/bin:/bin"}, check=False,
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rep = {k: (v["effective"], v["detail"]) for k, v in json.loads(proc.stdout).items()}
    assert rep["sched_fifo"] == (
        False,
        "not permitted: Operation not permitted; needs root (CAP_SYS_NICE) or RLIMIT_RTPRIO >= 10",
    )
    assert rep["mlock"] == (
        False,
        "failed: Operation not permitted; needs root (CAP_IPC_LOCK) or RLIMIT_MEMLOCK above "
        "the process size (now 0 kB)",
    )
    assert rep["cpu_dma_latency"] == (
        False,
        f"failed: Permission denied; needs write access to /dev/cpu_dma_latency (root); {DMA_OFF}",
    )
    assert rep["spin_margin"] == (
        False,
        "ignored: only safe under SCHED_FIFO (a spinning task can be preempted)",
    )


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (
            ("--fifo", "100"),
            "bench-server: option --fifo: runtime.realtime.fifo_priority: "
            "Input should be less than or equal to 99 (got 100)",
        ),
        (
            ("--fifo", "-1"),
            "bench-server: option --fifo: runtime.realtime.fifo_priority: "
            "Input should be greater than or equal to 0 (got -1)",
        ),
        (
            ("--timer-slack-ns", "50001"),
            "bench-server: option --timer-slack-ns: runtime.realtime.timer_slack_ns: "
            "Input should be less than or equal to 50000 (got 50001)",
        ),
        (
            ("--spin-margin-us", "501"),
            "bench-server: option --spin-margin-us: runtime.realtime.spin_margin_s: "
            "Input should be less than or equal to 0.0005 (got 0.000501)",
        ),
        (("--cpus", "-1"), "bench-server run: error: argument --cpus: CPU list like 1 or 0,1"),
        (
            ("--cpus", "0,x"),
            "bench-server run: error: argument --cpus: CPU list like 1 or 0,1: "
            "invalid literal for int() with base 10: 'x'",
        ),
        (("--fifo", "high"), "bench-server run: error: argument --fifo: invalid int value: 'high'"),
        (
            ("--loop", "trio"),
            "bench-server run: error: argument --loop: invalid choice: 'trio'",
        ),
    ],
)
def test_bad_values_are_configuration_errors(
    tmp_path: Path, options: tuple[str, ...], message: str
) -> None:
    proc = subprocess.run(
        _argv(tmp_path, "--duration", "0.1", *options),
        capture_output=True, text=True, cwd=tmp_path, timeout=DEADLINE_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith(message), proc.stderr
    assert not (tmp_path / "t.bstl").exists()  # refused before anything ran


def test_a_negative_cpu_in_the_configuration_file_is_a_configuration_error(
    tmp_path: Path,
) -> None:
    cfg = tmp_path / "bench.toml"
    cfg.write_text("[runtime.realtime]\ncpus = [0, -1]\n")
    proc = subprocess.run(
        _argv(tmp_path, "--config", str(cfg), "--duration", "0.1"),
        capture_output=True, text=True, cwd=tmp_path, timeout=DEADLINE_S, check=False,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"bench-server: {cfg}: runtime.realtime.cpus.1: "
        "Input should be greater than or equal to 0 (got -1)"
    ]
