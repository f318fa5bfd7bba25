"""docker/: the compose files validated by a real compose implementation, their commands by the real `hdt`.

No container engine runs here, so the files are checked as far as a compose implementation goes without one
(`docker compose config`, or Debian's `docker-compose` 1.29 that `make test` installs): the resolved
configuration, every service's command parsed by the `hdt` command itself, health checks, loopback-only
ports, the volume; the build context by docker-py's own `.dockerignore` matcher (the library
`docker-compose` builds with); the Dockerfile's stages and user. `hdt up` runs the same topology as
processes (tests/test_up.py, tests/test_faults.py).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from functools import cache
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from hdt_service.cli import app

REPO = Path(__file__).resolve().parents[1]
COMPOSE = REPO / "docker" / "compose.yaml"
CELL1 = REPO / "docker" / "compose.cell1.yaml"
NO_COMPOSE = "no compose implementation (docker compose or Debian's docker-compose; make test installs it: " \
             ".ci/system-deps.sh)"  # fmt: skip


@cache
def compose_command() -> list[str] | None:
    """``docker compose`` where that plugin works, else ``docker-compose``, else None."""
    if shutil.which("docker"):
        r = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
        if r.returncode == 0:
            return ["docker", "compose"]
    exe = shutil.which("docker-compose")
    return [exe] if exe else None


pytestmark = pytest.mark.skipif(compose_command() is None, reason=NO_COMPOSE)


def run_config(*files: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    args = [*compose_command(), *(a for f in files for a in ("-f", str(f))), "config"]
    full = {k: v for k, v in os.environ.items() if not k.startswith("HDT_")}
    return subprocess.run(args, capture_output=True, text=True, env={**full, **(env or {})}, cwd=REPO)


def resolved(*files: Path) -> dict:
    """The configuration as the compose implementation resolves it (anchors, merges, variables), as data."""
    r = run_config(*files, env={"HDT_API_TOKEN": "test-token"})
    assert r.returncode == 0, r.stderr
    if compose_command()[:2] == ["docker", "compose"]:
        return json.loads(subprocess.run([*compose_command(), *(a for f in files for a in ("-f", str(f))), "config",
                                          "--format", "json"], capture_output=True, text=True, check=True,
                                         env={**os.environ, "HDT_API_TOKEN": "test-token"}).stdout)  # fmt: skip
    # docker-compose 1.29 prints YAML only: read it with the YAML library of the interpreter that runs it.
    python = Path(compose_command()[0]).read_text().splitlines()[0].removeprefix("#!").strip()
    conv = subprocess.run([python, "-c", "import json, sys, yaml; print(json.dumps(yaml.safe_load(sys.stdin)))"],
                          input=r.stdout, capture_output=True, text=True, check=True)  # fmt: skip
    return json.loads(conv.stdout)


def hdt_services(cfg: dict) -> dict[str, dict]:
    return {name: svc for name, svc in cfg["services"].items() if svc.get("image", "").startswith("hdt")}


def test_the_compose_files_are_valid_for_a_real_compose_implementation() -> None:
    for files in ((COMPOSE,), (COMPOSE, CELL1)):
        r = run_config(*files, env={"HDT_API_TOKEN": "test-token"})
        assert r.returncode == 0, f"{files}: {r.stderr}"
    assert not COMPOSE.read_text().startswith("name:") and "\nname:" not in COMPOSE.read_text()


def test_without_an_api_token_compose_refuses_and_says_which_variable() -> None:
    r = run_config(COMPOSE)
    assert r.returncode != 0
    assert "HDT_API_TOKEN" in r.stderr


def _command_path(args: list[str]) -> tuple[Any, list[str], list[str]]:
    """The hdt (sub)command ``args`` names (click's command, as typer builds it), the words naming it, the rest."""
    cmd = typer.main.get_command(app)
    path: list[str] = []
    rest = list(args)
    while hasattr(cmd, "get_command") and rest and not rest[0].startswith("-"):
        sub = cmd.get_command(cmd.context_class(cmd), rest[0])
        assert sub is not None, f"`hdt {' '.join([*path, rest[0]])}` is not an hdt command"
        cmd, path = sub, [*path, rest.pop(0)]
    return cmd, path, rest


def test_every_service_command_is_a_real_hdt_command_with_options_it_accepts() -> None:
    services = hdt_services(resolved(COMPOSE, CELL1))
    assert {"twin", "simtwin", "perception", "planner", "api", "twin-cell1", "planner-cell1"} <= set(services)
    runner = CliRunner()
    for name, svc in services.items():
        cmd, path, rest = _command_path(list(svc["command"]))
        assert path, f"{name}: {svc['command']}"
        res = runner.invoke(app, [*path, "--help"])
        assert res.exit_code == 0, f"{name}: hdt {' '.join(path)} --help: {res.output}"
        cmd.make_context(f"hdt {' '.join(path)}", list(rest), resilient_parsing=False)  # a bad option raises
        for arg in rest:  # files the command names are in the image (the build context)
            if arg.startswith(("pose_data/", "h36m:pose_data/")):
                assert (REPO / arg.removeprefix("h36m:")).is_file(), f"{name}: {arg} is not in the repository"


def test_every_hdt_service_is_a_client_of_the_router_with_a_health_check_and_a_restart_policy() -> None:
    cfg = resolved(COMPOSE, CELL1)
    router = cfg["services"]["zenoh"]
    assert router["image"].startswith("eclipse/zenoh:")
    assert router["healthcheck"]["test"]
    for name, svc in hdt_services(cfg).items():
        env = svc["environment"]
        assert env["HDT_ZENOH_MODE"] == "client" and env["HDT_ZENOH_CONNECT"] == "tcp/zenoh:7447", name
        assert svc["restart"] in ("unless-stopped", "always", "on-failure"), name
        assert svc["depends_on"]["zenoh"]["condition"] == "service_healthy", name
        for dep in svc["depends_on"].values():
            assert dep["condition"] == "service_healthy", name
        test = " ".join(svc["healthcheck"]["test"])
        assert "hdt health" in test and env.get("HDT_SERVICE"), name
        assert any(str(v).endswith(":/data") or "/data" in str(v) for v in svc["volumes"]), name
    cells = {svc["environment"]["HDT_CELL"] for svc in hdt_services(cfg).values()}
    assert cells == {"cell0", "cell1"}
    # the health check's service names are ones `hdt health` knows: the liveliness name each command declares
    for name, svc in hdt_services(cfg).items():
        declared = svc["command"][1] if svc["command"][0] == "serve" else svc["command"][0]
        assert svc["environment"]["HDT_SERVICE"] == declared, name


def test_published_ports_are_on_the_host_loopback_only() -> None:
    cfg = resolved(COMPOSE, CELL1)
    published = []
    for name, svc in cfg["services"].items():
        for p in svc.get("ports", []):
            ip = p.get("host_ip") if isinstance(p, dict) else str(p).split(":")[0]
            published.append((name, ip))
    assert published and all(ip == "127.0.0.1" for _, ip in published), published
    assert {"api", "viz", "zenoh"} <= {n for n, _ in published}


def test_the_api_token_reaches_the_api_container_and_the_store_is_on_the_volume() -> None:
    api = resolved(COMPOSE)["services"]["api"]
    assert api["environment"]["HDT_API_TOKEN"] == "test-token"
    assert "/data/" in " ".join(api["command"])


def test_the_build_context_holds_the_package_and_not_the_venv_git_runs_or_a_users_h36m(tmp_path: Path) -> None:
    """docker-py's matcher (what docker-compose builds with) on a copy of the tree with the things to keep out."""
    python = None
    if shutil.which("docker-compose"):
        python = Path(shutil.which("docker-compose")).read_text().splitlines()[0].removeprefix("#!").strip()
    probe = subprocess.run([python or "python3", "-c", "import docker.utils.build"], capture_output=True)
    if python is None or probe.returncode != 0:
        pytest.skip("docker-py (Debian's python3-docker, installed with docker-compose) is not available")
    root = tmp_path / "repo"
    for rel in (".dockerignore", "pyproject.toml", "requirements.lock", "README.md", "docker/Dockerfile",
                "hdt_service/cli.py", "models/ac-hpe.pt", "pose_data/demo/cameras.json",
                ".venv/bin/python", ".git/HEAD", "runs/api/hdt.db", "pose_data/h36m/data_3d_h36m.npz",
                "hdt_service/__pycache__/cli.cpython-311.pyc", "live.rrd", "tests/test_x.py"):  # fmt: skip
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        src = REPO / rel
        (root / rel).write_bytes(src.read_bytes() if rel == ".dockerignore" else b"x")
    code = ("import json, sys; from docker.utils.build import exclude_paths; "
            "pats = [l.strip() for l in open(sys.argv[1] + '/.dockerignore') if l.strip() and not l.startswith('#')]; "
            "print(json.dumps(sorted(exclude_paths(sys.argv[1], pats))))")  # fmt: skip
    sent = set(json.loads(subprocess.run([python, "-c", code, str(root)], capture_output=True, text=True,
                                         check=True).stdout))  # fmt: skip
    assert {"pyproject.toml", "requirements.lock", "docker/Dockerfile", "hdt_service/cli.py", "models/ac-hpe.pt",
            "pose_data/demo/cameras.json"} <= sent  # fmt: skip
    for kept_out in (".venv/", ".git/", "runs/", "pose_data/h36m/", "__pycache__", ".rrd", "tests/"):
        assert not any(kept_out in p for p in sent), (kept_out, sorted(sent))


def test_the_image_is_multi_stage_runs_as_a_user_has_a_health_check_and_takes_torch_from_the_cpu_index() -> None:
    text = (REPO / "docker" / "Dockerfile").read_text()
    stages = [line for line in text.splitlines() if line.startswith("FROM ")]
    assert len(stages) == 2 and " AS builder" in stages[0]
    final = text[text.rindex(stages[1]):]
    assert "build-essential" not in final and "COPY --from=builder" in final
    users = [line.split()[1] for line in final.splitlines() if line.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert "HEALTHCHECK" in final and "hdt health" in final
    # the kernels and codebooks are built into the image, into caches the user owns, before USER switches
    warm = final.index("RUN hdt warm-up")
    assert warm < final.rindex("USER ") and "chown -R hdt:hdt /opt/hdt/.cache" in final[warm:].splitlines()[0]
    assert "NUMBA_CACHE_DIR=/opt/hdt/.cache/numba" in final and "HDT_OBJECTS_CACHE=/opt/hdt/.cache/objects" in final
    assert "download.pytorch.org/whl/cpu" in text and "grep -E '^torch==' requirements.lock" in text
