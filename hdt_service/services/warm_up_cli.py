"""``hdt warm-up`` (mounted by ``hdt_service/cli.py``): compile now what a service would compile at its first start.

The planner's controllers and separation limit, the object estimator and the perception service's causal
lifter stream run numba kernels (``cache=True``) that compile on their first call and are cached on disk
after that, and the estimator builds a codebook per object (cached too). A service does its part before it
declares itself up (its warm-up), which on a fresh install took 23 s (planner) and 18 s plus the codebooks
(objects) here (``docs/deployment.md``). This command does the same work once, with no bus, so that the
caches are full before any service starts: the container image runs it at build time, and a user can run it
after ``make`` on a new machine.

Only typer is imported here; the planner, the estimator and the lifter load inside the command.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

WHAT = ("planner", "objects", "lifter")


def warm_up_command(
    services: Annotated[str, typer.Option(
        help="what to warm up, comma-separated: planner, objects, lifter")] = ",".join(WHAT),
    objects: Annotated[list[Path] | None, typer.Option(
        help="an OBJECTS.toml whose codebooks to build (repeatable) [default: the simulated cell's, as `hdt serve "
             "objects` without --objects uses, and the bundled pose_data/demo/objects/objects.toml]")] = None,
) -> None:
    """Compile the planner's, the object estimator's and the lifter stream's kernels and build the object
    codebooks, into their caches.

    The planner part uses the planner section of the environment (HDT_PLANNER__CONTROLLER, __TASK, __RATE_HZ,
    ...; TOML [planner]), as `hdt serve planner` would. numba's cache is NUMBA_CACHE_DIR if set, else the
    package's __pycache__ folders; the codebooks' is HDT_OBJECTS_CACHE, else ~/.cache/hdt/objects.
    """
    from hdt_service.config import validation_message

    chosen = [w.strip() for w in services.split(",") if w.strip()]
    unknown = sorted(set(chosen) - set(WHAT))
    if unknown or not chosen:
        raise typer.BadParameter(f"--services: {', '.join(unknown) or 'none given'}; choose from {', '.join(WHAT)}")
    try:
        if "planner" in chosen:
            _planner()
        if "objects" in chosen:
            _objects(objects or _default_objects_files())
        if "lifter" in chosen:
            _lifter()
    except ValueError as e:  # pydantic's ValidationError, ObjectsFileError, PolicyError, MeshError
        raise typer.BadParameter(validation_message(e)) from None


def _planner() -> None:
    from hdt_service.planning.factory import make_controller, warm_up
    from hdt_service.services.planner import PlannerSettings, decision_env, tick_limit
    from hdt_service.sim.robot import load_ur3

    cfg = PlannerSettings().planner
    env = decision_env(cfg)
    t0 = time.perf_counter()
    controller = make_controller(cfg.controller, cfg.task, env, policy=cfg.policy, hybrid_policy=cfg.hybrid_policy)
    seconds = warm_up(controller, cfg.task, env, limit=tick_limit(cfg, load_ur3())[1])
    typer.echo(f"planner: controller {controller.name} on {cfg.task} and its separation limit warmed up in "
               f"{seconds:.1f} s ({time.perf_counter() - t0:.1f} s with loading)")


def _default_objects_files() -> list[Path]:
    from hdt_service.services.objects_config import sim_cell_objects_file

    bundled = Path(__file__).resolve().parents[2] / "pose_data" / "demo" / "objects" / "objects.toml"
    return [sim_cell_objects_file(), *([bundled] if bundled.is_file() else [])]


def _objects(files: list[Path]) -> None:
    from hdt_service.services.objects import ObjectsConfig, make_tracks

    for path in files:
        t0 = time.perf_counter()
        tracks, _camera = make_tracks(ObjectsConfig(objects_file=path))
        typer.echo(f"objects {path}: {', '.join(tr.spec.id for tr in tracks)}: codebooks and estimators warmed "
                   f"up in {time.perf_counter() - t0:.1f} s")


def _lifter() -> None:
    from hdt_service.perception.lifter.causal import warm_up

    typer.echo(f"lifter: the causal stream's kernel warmed up in {warm_up():.1f} s")
