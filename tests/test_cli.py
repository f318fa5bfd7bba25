"""What users expect of the ``hdt`` command itself: version, ``-h``, honest group help, flags, one error style."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from hdt_service import package_version
from hdt_service.cli import app

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "pose_data" / "sample"


def _command_paths(cmd, path: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command and group under ``cmd`` as its argument path (the root is ``()``)."""
    out = [path]
    for name, sub in getattr(cmd, "commands", {}).items():
        out += _command_paths(sub, (*path, name))
    return out


ROOT = typer.main.get_command(app)
PATHS = _command_paths(ROOT)
GROUPS = [name for name, cmd in ROOT.commands.items() if hasattr(cmd, "commands")]


def _invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def test_version_names_the_package_version_and_the_checkouts_commit() -> None:
    res = subprocess.run([sys.executable, "-m", "hdt_service.cli", "--version"], capture_output=True, text=True,
                         timeout=60, cwd=REPO)  # fmt: skip
    assert res.returncode == 0, res.stderr
    commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, cwd=REPO)
    assert res.stdout.startswith(f"hdt {package_version()}")
    if commit.returncode == 0:  # a git checkout
        assert f"commit {commit.stdout.strip()}" in res.stdout


@pytest.mark.parametrize("path", PATHS, ids=lambda p: " ".join(p) or "hdt")
def test_every_command_answers_dash_h_like_dash_dash_help(path: tuple[str, ...]) -> None:
    short, long = _invoke(*path, "-h"), _invoke(*path, "--help")
    assert short.exit_code == 0, short.output
    assert short.output == long.output and short.output.startswith("Usage:")


@pytest.mark.parametrize("path", PATHS, ids=lambda p: " ".join(p) or "hdt")
def test_boolean_flags_are_shown_as_flags(path: tuple[str, ...]) -> None:
    out = _invoke(*path, "-h").output
    assert "<bool>" not in out
    assert "│" not in out  # plain help, no boxes


@pytest.mark.parametrize("group", GROUPS)
def test_group_help_promises_only_the_commands_it_has(group: str) -> None:
    cmd = ROOT.commands[group]
    listed = re.sub(r"\([^)]*\)", "", cmd.help).split(":", 1)[1]  # "Train models: lifter, policy (PPO)."
    promised = set(re.findall(r"[a-z0-9-]+", listed))
    assert promised == set(cmd.commands), (cmd.help, sorted(cmd.commands))


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["data", "synth", "--out", "x", "--seed", "-3"], ["'--seed'"]),
        (["train", "worker-hmm", "--data", "x.npz", "--out", "y.npz", "--seed", "-3"], ["'--seed'"]),
        (["train", "lifter", "--config", "x.toml", "--seed", "-3"], ["'--seed'"]),
        (["replay", "video:x.mp4"], ["h36m:FILE or rec:FILE"]),
        (["replay", "--nope"], ["No such option: --nope", "hdt replay --help"]),
        (["nope"], ["No such command 'nope'"]),
        (["demo", "--port", "70000"], ["'--port'"]),
        (["serve", "twin", "--status-interval", "0"], ["status_interval_s"]),
        (["eval", "h36m", "--data-3d", "x.npz", "--out", "o"], ["--model or --predictions"]),
        (["viz"], ["--save FILE and/or --serve"]),
        (["data", "synth", "--out", str(SAMPLE / "cameras.json")], ["cameras.json: is an existing file"]),
        (["viz", "--save", "x.rrd", "--duration", "-1"], ["'--duration'"]),
        (["serve", "twin", "--listen", "garbage"], ["--listen: 'garbage' is not a Zenoh endpoint"]),
        (["serve", "simtwin", "--connect", "tcp/127.0.0.1:7447,7448"], ["--connect: '7448'"]),
        (["replay", f"h36m:{SAMPLE / 'data_3d_h36m.npz'}", "--subject", "S9", "--action", "Walk", "--offset",
          "a,b,c"], ["--offset must be x,y,z metres"]),
    ],
)
def test_a_bad_invocation_is_one_error_line_and_exit_2(args: list[str], words: list[str]) -> None:
    res = _invoke(*args)
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_eval_with_out_naming_a_file_ends_in_one_error_line_not_a_traceback() -> None:
    sample_3d = str(SAMPLE / "data_3d_h36m.npz")
    res = _invoke("eval", "h36m", "--data-3d", sample_3d, "--predictions", sample_3d, "--subjects", "S9", "--out",
                  sample_3d)  # fmt: skip
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    last = res.output.strip().splitlines()[-1]  # after the scoring's progress bar
    assert last.startswith("error: ") and "data_3d_h36m.npz: is an existing file" in last


def test_a_service_that_cannot_start_is_one_error_line_and_exit_1(monkeypatch) -> None:
    from hdt_service.services import twin

    def taken(settings, **kwargs):
        raise RuntimeError("Can not create a new TCP listener bound to tcp/127.0.0.1:7447")

    monkeypatch.setattr(twin, "run", taken)
    res = _invoke("serve", "twin")
    assert res.exit_code == 1, res.output
    assert res.output.strip() == ("error: hdt serve twin: RuntimeError: Can not create a new TCP listener bound to "
                                  "tcp/127.0.0.1:7447")  # fmt: skip


def _captured_settings(monkeypatch, module, attr: str) -> list:
    got: list = []
    monkeypatch.setattr(module, attr, lambda *a, **kw: got.append(next(x for x in a if hasattr(x, "zenoh_listen"))))
    return got


ENDPOINTS = ["--listen", "tcp/127.0.0.1:17001,tcp/127.0.0.1:17002", "--connect", "tcp/127.0.0.1:17003"]


def _assert_endpoints(got: list) -> None:
    assert len(got) == 1
    assert got[0].zenoh_listen == ["tcp/127.0.0.1:17001", "tcp/127.0.0.1:17002"]
    assert got[0].zenoh_connect == ["tcp/127.0.0.1:17003"]


def test_serve_twin_takes_listen_and_connect_over_the_environment(monkeypatch) -> None:
    from hdt_service.services import twin

    monkeypatch.setenv("HDT_ZENOH_LISTEN", "tcp/127.0.0.1:17999")
    got = _captured_settings(monkeypatch, twin, "run")
    res = _invoke("serve", "twin", *ENDPOINTS, "--status-interval", "3")
    assert res.exit_code == 0, res.output
    _assert_endpoints(got)
    assert got[0].twin.status_interval_s == 3


def test_serve_simtwin_takes_listen_and_connect(monkeypatch) -> None:
    from hdt_service.services import simtwin

    got = _captured_settings(monkeypatch, simtwin, "run")
    res = _invoke("serve", "simtwin", *ENDPOINTS, "--task", "none")
    assert res.exit_code == 0, res.output
    _assert_endpoints(got)


def test_serve_perception_takes_listen_and_connect(monkeypatch) -> None:
    from hdt_service.services import perception

    got = _captured_settings(monkeypatch, perception, "serve")
    res = _invoke("serve", "perception", "--cameras-file", str(SAMPLE / "cameras.json"), "--subject", "S9",
                  "--model", "mlp", *ENDPOINTS)  # fmt: skip
    assert res.exit_code == 0, res.output
    _assert_endpoints(got)


def test_without_the_flags_the_endpoints_come_from_the_environment(monkeypatch) -> None:
    from hdt_service.services import twin

    monkeypatch.setenv("HDT_ZENOH_CONNECT", "tcp/127.0.0.1:17998")
    got = _captured_settings(monkeypatch, twin, "run")
    assert _invoke("serve", "twin").exit_code == 0
    assert got[0].zenoh_connect == ["tcp/127.0.0.1:17998"]


def test_hdt_log_level_is_documented() -> None:
    assert "HDT_LOG_LEVEL" in _invoke("-h").output
    assert "HDT_LOG_LEVEL" in (REPO / "README.md").read_text()
    settings = (REPO / "docs" / "conventions.md").read_text().split("## Settings", 1)[1].split("\n## ", 1)[0]
    assert "HDT_LOG_LEVEL" in settings


def test_an_unknown_hdt_log_level_logs_at_info_and_says_so(monkeypatch, caplog) -> None:
    import logging

    from hdt_service.logs import setup_logging

    monkeypatch.setenv("HDT_LOG_LEVEL", "loud")
    before = logging.getLogger().level
    try:
        with caplog.at_level(logging.WARNING, logger="hdt"):
            setup_logging("test")
            assert logging.getLogger().level == logging.INFO
    finally:
        logging.getLogger().setLevel(before)
    assert "HDT_LOG_LEVEL='LOUD' is not one of DEBUG, INFO" in caplog.text
