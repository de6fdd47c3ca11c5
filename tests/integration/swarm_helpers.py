"""Helpers for multi-process tests: configs in tmp dirs, launching, finding leftover processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"


def swarm_config(
    tmp_path: Path, name: str, source: str = "corridor_fast.toml", **replace: str
) -> Path:
    """A copy of a test config with its own swarm name (so parallel tests never share keys)."""
    text = (DATA / source).read_text(encoding="utf-8")
    text = text.replace('name = "corridorfast"', f'name = "{name}"')
    for old, new in replace.items():
        assert old in text, f"{old!r} not in {source}"
        text = text.replace(old, new)
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def swarmform(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarmform.apps.cli", *args]


def launch(
    config: Path, out: Path, *extra: str, timeout_s: float = 150.0
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        swarmform("launch", str(config), "--out", str(out), "--quiet", "--no-plots", *extra),
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=ROOT,
    )


def metrics(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    return data


def processes_mentioning(marker: str) -> list[int]:
    """PIDs (other than ours) whose command line contains `marker`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmdline:
            found.append(int(entry.name))
    return found


def wait_for(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()
