"""``clients/api_task.py``: assign a task and follow it to completion, with httpx and websockets only."""

from __future__ import annotations

import ast
import subprocess
import sys
import time
from pathlib import Path

from api_server import running_api

from hdt_service.twin import schema as s

CLIENT = Path(__file__).resolve().parents[1] / "clients" / "api_task.py"


def test_the_client_imports_nothing_of_hdt() -> None:
    tree = ast.parse(CLIENT.read_text())
    names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert names - set(sys.stdlib_module_names) == {"httpx", "websockets"}


def test_the_client_assigns_a_task_and_follows_the_planners_progress_to_success(tmp_path) -> None:
    with running_api(tmp_path / "c.db") as api:
        token = api.hub.declare_alive("planner")  # the test plays the planner

        def on_task(d) -> None:  # accept the assignment, go through a stage, succeed
            msg = d.message
            if msg.status != "pending":
                return
            pub = api.hub.publisher(api.hub.keys.task_progress(msg.id))
            steps = [("accepted", "approach"), ("stage", "execute"), ("succeeded", "done")]
            for seq, (event, stage) in enumerate(steps):
                time.sleep(0.4)
                pub.put(s.TaskProgress(t_ns=time.time_ns(), seq=seq, id=msg.id, kind=msg.kind, event=event,
                                       stage=stage))  # fmt: skip

        sub = api.hub.subscribe(api.hub.keys.tasks, on_task, expected=s.Task)
        try:
            res = subprocess.run([sys.executable, str(CLIENT), "--url", api.url, "--token", api.token, "--kind",
                                  "button_press", "--target", "0.3,0.1,0.05", "--rate", "20", "--timeout", "30"],
                                 capture_output=True, text=True, timeout=60)  # fmt: skip
        finally:
            sub.close()
            token.undeclare()
    assert res.returncode == 0, res.stdout + res.stderr
    out = res.stdout
    assert "assigned t" in out and "planner: accepted, stage approach" in out and "planner: succeeded" in out
    assert out.strip().splitlines()[-1].split(": ", 1)[1].startswith("succeeded")


def test_a_wrong_token_is_exit_2_with_the_reason(tmp_path) -> None:
    with running_api(tmp_path / "w.db") as api:
        res = subprocess.run([sys.executable, str(CLIENT), "--url", api.url, "--token", "nope"], capture_output=True,
                             text=True, timeout=60)  # fmt: skip
    assert res.returncode == 2 and "403: wrong API token" in res.stderr
