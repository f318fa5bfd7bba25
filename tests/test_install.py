"""What `make install` runs: pinned build tools first, torch's CPU build by default on Linux, a GPU opt-in."""

from __future__ import annotations

import platform
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PINS = [ln.split("==") for ln in (REPO / "requirements.lock").read_text().split() if "==" in ln]
LOCK = {name.lower(): version for name, version in PINS}
CPU_INDEX = "https://download.pytorch.org/whl/cpu"


def _plan(tmp_path: Path, *overrides: str) -> list[str]:
    """The commands `make install` would run for a fresh venv in ``tmp_path`` (``make -n``)."""
    if shutil.which("make") is None:
        pytest.skip("no make")
    res = subprocess.run(["make", "-n", "install", f"VENV={tmp_path / 'venv'}", *overrides], cwd=REPO,
                         capture_output=True, text=True, timeout=30, check=True)  # fmt: skip
    return res.stdout.splitlines()


def _major(version: str) -> int:
    return int(version.split(".")[0])


def test_the_build_tools_are_pinned_and_new_enough_for_the_spdx_license() -> None:
    assert {"pip", "setuptools", "wheel"} <= set(LOCK)
    requires = tomllib.loads((REPO / "pyproject.toml").read_text())["build-system"]["requires"]
    (setuptools,) = [r for r in requires if r.startswith("setuptools")]
    assert _major(re.search(r">=\s*([\d.]+)", setuptools)[1]) >= 77
    assert _major(LOCK["setuptools"]) >= 77


def test_a_fresh_venv_gets_the_locked_build_tools_before_anything_else(tmp_path) -> None:
    plan = _plan(tmp_path)
    tools = next(i for i, c in enumerate(plan) if "setuptools==" in c)
    assert all(f"{t}=={LOCK[t]}" in plan[tools] for t in ("pip", "setuptools", "wheel"))
    assert tools < next(i for i, c in enumerate(plan) if "-r requirements.lock" in c)
    assert tools < next(i for i, c in enumerate(plan) if "-e ." in c)


@pytest.mark.skipif(platform.system() != "Linux", reason="the CPU default is for Linux")
def test_torch_comes_from_the_cpu_index_alone_by_default_on_linux(tmp_path) -> None:
    plan = _plan(tmp_path)
    (torch,) = [c for c in plan if f"torch=={LOCK['torch']}" in c]
    assert f"--index-url {CPU_INDEX}" in torch and "--no-deps" in torch
    assert plan.index(torch) < next(i for i, c in enumerate(plan) if "-r requirements.lock" in c)


def test_a_gpu_user_names_another_index_and_gets_its_dependencies(tmp_path) -> None:
    index = "https://download.pytorch.org/whl/cu128"
    (torch,) = [c for c in _plan(tmp_path, f"TORCH_INDEX={index}") if f"torch=={LOCK['torch']}" in c]
    assert f"--index-url {index}" in torch and "--no-deps" not in torch
    (default,) = [c for c in _plan(tmp_path, "TORCH_INDEX=") if f"torch=={LOCK['torch']}" in c]
    assert "--index-url" not in default


def test_the_install_compiles_the_kernels_after_the_project_is_in(tmp_path) -> None:
    """The first `hdt demo` must not wait a minute for numba: `make install` runs `hdt warm-up` last."""
    plan = _plan(tmp_path)
    (warm,) = [i for i, c in enumerate(plan) if c.endswith("/bin/hdt warm-up")]
    assert warm > next(i for i, c in enumerate(plan) if "-e ." in c)
