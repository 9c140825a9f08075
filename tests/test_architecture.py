"""Architecture: every module imports on its own; the domain packages stay sans-I/O."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "bench_server"
MODULES = sorted(
    ".".join(p.relative_to(PKG.parent).with_suffix("").parts).removesuffix(".__init__")
    for p in PKG.rglob("*.py")
    if p.name != "__main__.py"
)
DOMAIN = ("plant", "plc", "ecu", "core")
FORBIDDEN = {
    "asyncio", "socket", "selectors", "time", "logging", "threading",
    "can", "isotp", "udsoncan", "pymodbus", "asyncua", "zmq", "pydantic", "uvloop",
    "multiprocessing", "concurrent", "dask", "distributed", "tqdm",
}  # fmt: skip


def test_each_module_imports_in_a_fresh_interpreter() -> None:
    code = "import importlib, sys\nfor m in sys.argv[1:]:\n    importlib.import_module(m)\n"
    for mod in MODULES:
        proc = subprocess.run(
            [sys.executable, "-c", code, mod], capture_output=True, text=True, check=False
        )
        assert proc.returncode == 0, f"{mod}: {proc.stderr}"


@pytest.mark.parametrize(
    "path",
    [p for sub in DOMAIN for p in sorted((PKG / sub).rglob("*.py")) if (PKG / sub).is_dir()],
    ids=lambda p: str(p.relative_to(PKG)),
)
def test_domain_packages_import_no_io(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    modules: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            modules.add(node.module)
    assert not {m.split(".")[0] for m in modules} & FORBIDDEN
    # the domain never imports config (config builds the domain's records)
    assert not [m for m in modules if m.startswith("bench_server.config")]


def _imports(path: Path) -> set[str]:
    modules: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            modules |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            modules.add(node.module)
    return modules


_BS = "bench_server."
LAYER_RULES = [
    ("runtime", tuple(_BS + m for m in ("plant", "io", "plc", "ecu", "config"))),
    # io may name the configuration (its endpoint sections, the control request schemas)
    ("io", tuple(_BS + m for m in ("plant", "plc", "ecu", "runtime"))),
    ("station", tuple(_BS + m for m in ("io", "runtime", "config"))),
    # processes joins the runtime and the endpoints (composition, like app); nothing below
    # it may name it
    *((pkg, (_BS + "processes", _BS + "app")) for pkg in ("plant", "plc", "ecu", "io", "runtime")),
]


@pytest.mark.parametrize(("package", "forbidden"), LAYER_RULES)
def test_import_direction(package: str, forbidden: tuple[str, ...]) -> None:
    for path in sorted((PKG / package).rglob("*.py")):
        bad = [m for m in _imports(path) if m.startswith(forbidden)]
        assert bad == [], f"{path.relative_to(PKG)} imports {bad}"


AUTOMATION = PKG.parent / "automation"


@pytest.mark.parametrize(
    "path", sorted(AUTOMATION.rglob("*.py")), ids=lambda p: str(p.relative_to(AUTOMATION))
)
def test_the_reference_automation_is_only_a_client(path: Path) -> None:
    """It stands for the user's automation: protocols only, never the server's code."""
    assert not [m for m in _imports(path) if m.split(".")[0] == "bench_server"]


def test_the_automation_imports_in_a_fresh_interpreter_without_the_server() -> None:
    code = (
        "import sys, importlib\n"
        "for m in ('automation.cli', 'automation.procedures', 'automation.bench'):\n"
        "    importlib.import_module(m)\n"
        "assert not [m for m in sys.modules if m.startswith('bench_server')], 'server imported'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
