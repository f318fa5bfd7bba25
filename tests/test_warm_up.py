"""The services' warm-ups reach every compiled kernel their live loops call, so none compiles on the bus.

Each check runs in a fresh interpreter on an empty numba cache (``NUMBA_CACHE_DIR``), as a fresh install
does: in this interpreter earlier tests have long called every kernel, and a kernel loaded from the disk
cache leaves the kernels it calls without a signature of their own. On an empty cache every kernel the
warm-up reaches compiles, callees included, and one it does not reach has no signature: the check names it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import trimesh

_LIST = """
import json, sys, numba

def uncompiled(prefixes, skip=()):
    out = []
    for name, m in list(sys.modules.items()):
        if not name.startswith(prefixes) or name in skip:
            continue
        for v in vars(m).values():
            if isinstance(v, numba.core.registry.CPUDispatcher) and v.py_func.__module__ == name and not v.signatures:
                out.append(f"{name}.{v.py_func.__name__}")
    return sorted(out)
"""


def _run(code: str, cache: Path) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    res = subprocess.run([sys.executable, "-c", textwrap.dedent(_LIST) + textwrap.dedent(code)],
                         capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_the_planners_warm_up_calls_every_kernel_of_its_controller_and_limit(tmp_path: Path) -> None:
    got = _run("""
        from hdt_service.planning.factory import make_controller, warm_up
        from hdt_service.services.planner import Planner, PlannerConfig, decision_env
        from hdt_service.planning.ssm import SeparationLimit, SSMConfig
        from hdt_service.sim.robot import load_ur3
        cfg = PlannerConfig()
        env = decision_env(cfg)
        ctrl = make_controller(cfg.controller, cfg.task, env)
        seconds = warm_up(ctrl, cfg.task, env, limit=SeparationLimit(SSMConfig(), 0.002, 0.02, 0.01, load_ur3()))
        # the simulated worker's own motion models run in the env only, never in the live planner
        print(json.dumps({"seconds": seconds, "left": uncompiled(("hdt_service.planning", "hdt_service.sim"),
                                                                   skip=("hdt_service.sim.human.models",))}))
    """, tmp_path / "numba")
    assert got["left"] == [], got


@pytest.mark.slow
def test_the_object_estimators_warm_up_calls_every_kernel(tmp_path: Path) -> None:
    mesh = trimesh.creation.box((0.06, 0.04, 0.03))
    mesh.export(tmp_path / "box.stl")
    got = _run(f"""
        from pathlib import Path
        from hdt_service.perception.objects.codebook import get_codebook
        from hdt_service.perception.objects.encoder import load_encoder
        from hdt_service.perception.objects.estimate import Estimator
        from hdt_service.perception.objects.model import load_mesh
        enc = load_encoder("classical")
        model = load_mesh(Path({str(tmp_path / "box.stl")!r}))
        est = Estimator(model, get_codebook(model, enc, 200, directory=Path({str(tmp_path)!r})), enc)
        seconds = est.warm_up()
        print(json.dumps({{"seconds": seconds, "left": uncompiled(("hdt_service.perception.objects",))}}))
    """, tmp_path / "numba")
    assert got["left"] == [], got


def test_a_warm_up_leaves_the_controller_and_the_limit_as_new() -> None:
    from hdt_service.planning.factory import make_controller, warm_up
    from hdt_service.planning.ssm import SeparationLimit, SSMConfig
    from hdt_service.sim.env import EnvConfig
    from hdt_service.sim.robot import load_ur3

    ctrl = make_controller("mpc", "pick_place", EnvConfig())
    limit = SeparationLimit(SSMConfig(), 0.002, 0.02, 0.01, load_ur3())
    assert warm_up(ctrl, "pick_place", EnvConfig(), steps=15, limit=limit) > 0
    assert not limit._speeds  # the erratic worker's speeds are not held into what comes next
    assert ctrl._warm is None  # the MPC's warm start belongs to no episode


@pytest.mark.slow
def test_hdt_warm_up_fills_the_caches_so_a_second_run_builds_nothing(tmp_path: Path) -> None:
    env = {**os.environ, "HDT_OBJECTS_CACHE": str(tmp_path / "codebooks")}

    def warm_up() -> subprocess.CompletedProcess:
        res = subprocess.run([sys.executable, "-m", "hdt_service.cli", "warm-up"], env=env, capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, res.stderr[-3000:]
        return res

    first = warm_up()
    assert "planner: controller switcher on pick_place" in first.stdout, first.stdout
    # the simulated cell's board and cube, and the bundled demo's cube (the same mesh: one codebook)
    assert "board, pick_cube" in first.stdout and "pose_data/demo/objects/objects.toml: pick_cube" in first.stdout
    books = sorted(p.name for p in (tmp_path / "codebooks").glob("*.npz"))
    assert len(books) == 2, books
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "codebooks").glob("*.npz")}
    warm_up()
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "codebooks").glob("*.npz")} == stamps  # found, not rebuilt


def test_hdt_warm_up_refuses_an_unknown_part_in_one_line() -> None:
    from typer.testing import CliRunner

    from hdt_service.cli import app

    res = CliRunner().invoke(app, ["warm-up", "--services", "planner,perception"])
    assert res.exit_code == 2 and "perception; choose from planner, objects, lifter" in res.output


@pytest.mark.slow
def test_the_lifter_warm_up_calls_every_kernel_of_the_causal_stream(tmp_path: Path) -> None:
    got = _run("""
        from hdt_service.perception.lifter.causal import warm_up
        seconds = warm_up()
        print(json.dumps({"seconds": seconds, "left": uncompiled(("hdt_service.perception.lifter",))}))
    """, tmp_path / "numba")
    assert got["left"] == [], got
