"""The package layers (README "Architecture") hold, and the contract that says so can fail.

The contract lives in pyproject.toml ([tool.importlinter]); `make lint` runs `lint-imports`.
Here it runs on the real tree, then on a copy of the tree with one upward import added, which
each must break.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def lint_imports(cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(LINT_IMPORTS), "--config", "pyproject.toml", "--no-cache"],
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(cwd)},
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_layer_contracts_hold() -> None:
    result = lint_imports(ROOT)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    assert " 0 broken" in result.stdout


@pytest.fixture(scope="module")
def tree_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("tree")
    shutil.copytree(
        ROOT / "swarmform", root / "swarmform", ignore=shutil.ignore_patterns("__pycache__")
    )
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


@pytest.mark.parametrize(
    ("module", "line", "broken"),
    [
        ("core/_upward.py", "import swarmform.config", "core <- config"),
        ("vehicles/_upward.py", "import swarmform.console.status", "core <- config"),
        ("io/_upward.py", "import swarmform.transport.bus", "io works on messages"),
        ("transport/_upward.py", "import swarmform.runtime.clock", "transport is the bottom"),
        ("recording/_upward.py", "import swarmform.sim", "sim and recording are independent"),
        # swarmform.netem is an optional layer: once it exists, it is held to its place too.
        ("netem/__init__.py", "import swarmform.console", "core <- config"),
        ("core/_upward.py", "import zenoh", "core is pure"),
    ],
)
def test_an_upward_import_breaks_a_contract(
    tree_copy: Path, module: str, line: str, broken: str
) -> None:
    path = tree_copy / "swarmform" / module
    existed = path.exists()
    path.parent.mkdir(exist_ok=True)
    path.write_text(line + "\n", encoding="utf-8")
    try:
        result = lint_imports(tree_copy)
    finally:
        if not existed:
            path.unlink()
            if not any(path.parent.iterdir()):
                path.parent.rmdir()
    assert result.returncode == 1, result.stdout[-3000:]
    assert f"{broken}" in result.stdout.split("Broken contracts")[-1], result.stdout[-3000:]


# What an agent process must never load: its RSS is the per-drone cost on a companion
# computer (issue 12). scipy stays a dependency of the simulator, console and tests only.
HEAVY_FOR_AN_AGENT = ("scipy", "matplotlib", "textual", "numpy.f2py", "PIL", "rich")

AGENT_RUN = """
import json, sys
from swarmform.apps.cli import main
code = main(sys.argv[1:])
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""


def test_an_agent_process_stays_lean(tmp_path: Path) -> None:
    """A real `swarmform agent` (corridor config, sim vehicle, its own Zenoh peer session on
    127.0.0.1) ticks for a second and a half; afterwards none of the heavy packages is in its
    ``sys.modules``, so none is on its import chain or imported lazily by its tick."""
    from tests.conftest import free_port

    argv = ["agent", "--config", str(ROOT / "configs/scenarios/corridor.toml"), "--id", "uav1"]
    argv += ["--autostart", "--duration", "1.5", "--insecure", "--mode", "peer"]
    argv += ["--listen", f"tcp/127.0.0.1:{free_port()}", "--log-level", "WARNING"]
    result = subprocess.run(
        [sys.executable, "-c", AGENT_RUN, *argv],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["code"] == 0, result.stderr[-3000:]
    modules = report["modules"]
    assert "swarmform.runtime.node" in modules and "zenoh" in modules
    loaded = [m for m in modules if m.startswith(tuple(h + "." for h in HEAVY_FOR_AN_AGENT))]
    loaded += [m for m in modules if m in HEAVY_FOR_AN_AGENT]
    assert not loaded, loaded[:20]
