#!/usr/bin/env python3
"""Assign a task through the hdt API and follow it to completion over the websocket.

Needs only ``pip install httpx websockets`` (not hdt). The task goes to ``POST /api/v1/tasks``
with the bearer token (``--token`` or ``HDT_API_TOKEN``: what ``hdt serve api`` printed or was
given); then the twin stream ``/ws/twin`` shows the task's message ``hdt/<cell>/task/<id>`` (its
bus status) and the planner's progress ``hdt/<cell>/task/<id>/progress``, printed as they change.

    python clients/api_task.py --kind pick_place --token "$HDT_API_TOKEN"
    python clients/api_task.py --url http://10.0.0.5:8000 --kind hand_over --assignee human --object wrench

Exit status: 0 succeeded, 1 failed or cancelled, 2 refused (bad token, bad request), 3 not
finished within --timeout (without a planner a task stays queued).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time

import httpx
import websockets

FINISHED = {"done": "succeeded", "failed": "failed", "cancelled": "cancelled"}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Assign a task through the hdt API and follow it to completion.")
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the API (default http://127.0.0.1:8000)")
    p.add_argument("--token", default=os.environ.get("HDT_API_TOKEN"), help="bearer token (default HDT_API_TOKEN)")
    p.add_argument("--kind", default="pick_place",
                   choices=["pick_place", "button_press", "drawer_open", "fetch_tool", "hand_over"])
    p.add_argument("--assignee", default="robot", choices=["robot", "human"])
    p.add_argument("--priority", type=int, default=0, help="0-100, higher first")
    p.add_argument("--target", default=None, metavar="X,Y,Z", help="target position, world metres")
    p.add_argument("--object", default=None, help="id of the object to act on")
    p.add_argument("--rate", type=float, default=5.0, help="websocket rate, Hz (1-60)")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds to follow the task")
    return p.parse_args(argv)


def task_body(args: argparse.Namespace) -> dict:
    target: dict = {}
    if args.target:
        target["position"] = [float(v) for v in args.target.split(",")]
    if args.object:
        target["object"] = args.object
    return {"kind": args.kind, "assignee": args.assignee, "priority": args.priority, "target": target}


async def follow(args: argparse.Namespace) -> int:
    if not args.token:
        print("error: no token: pass --token or set HDT_API_TOKEN", file=sys.stderr)
        return 2
    async with httpx.AsyncClient(base_url=args.url, timeout=10.0) as http:
        r = await http.post("/api/v1/tasks", json=task_body(args), headers={"Authorization": f"Bearer {args.token}"})
        if r.status_code != 201:
            print(f"error: {r.status_code}: {r.json().get('detail', r.text)}", file=sys.stderr)
            return 2
        task = r.json()
        print(f"assigned {task['id']}: {task['kind']} for the {task['assignee']}, {task['state']}")
        planner = (await http.get("/api/v1/status")).json()["services"]["planner"]
        if not planner:
            print("no planner is running (hdt serve planner): the task stays queued until one starts")
        code = await _watch(args, task["id"])
        final = (await http.get(f"/api/v1/tasks/{task['id']}")).json()
        print(f"{task['id']}: {final['state']}" + (f" ({final['reason']})" if final["reason"] else "")
              + (f" in {final['duration_s']:.1f} s" if final["duration_s"] is not None else ""))
        return code


async def _watch(args: argparse.Namespace, task_id: str) -> int:
    ws_url = args.url.replace("http://", "ws://").replace("https://", "wss://") + f"/ws/twin?rate={args.rate}"
    deadline = time.monotonic() + args.timeout
    last: tuple = ()
    async with websockets.connect(ws_url, max_size=16 << 20) as ws:
        while time.monotonic() < deadline:
            try:
                frame = json.loads(await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic())))
            except TimeoutError:
                break
            streams = frame["streams"]
            task = next((e["message"] for k, e in streams.items() if k.endswith(f"/task/{task_id}")), None)
            progress = next((e["message"] for k, e in streams.items() if k.endswith(f"/task/{task_id}/progress")),
                            None)
            now = (task and task["status"], progress and (progress["event"], progress["stage"]))
            if now != last:
                last = now
                line = f"  bus status {now[0] or '-'}"
                if progress:
                    line += f"; planner: {progress['event']}" + (f", stage {progress['stage']}" if progress["stage"]
                                                                 else "")  # fmt: skip
                    line += f" ({progress['reason']})" if progress["reason"] else ""
                print(line, flush=True)
            if task and task["status"] in FINISHED:
                return 0 if task["status"] == "done" else 1
    print(f"not finished within {args.timeout:g} s", file=sys.stderr)
    return 3


def main(argv: list[str] | None = None) -> int:
    return asyncio.run(follow(parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
