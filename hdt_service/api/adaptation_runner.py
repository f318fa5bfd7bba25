"""``hdt adapt`` for the API: a recorded interval -> ``hdt data from-recording`` -> ``hdt adapt``, in the background.

One run at a time (a second request while one runs is :class:`~hdt_service.api.context.AdaptationBusyError`,
409). :meth:`SubprocessAdaptation.start` checks the request before anything starts (a recording that
covers the interval, the file on disk: :class:`~hdt_service.api.context.AdaptationRequestError`, 4xx)
and then returns at once; a thread runs the two commands as child processes (the API's event loop and
its CPU stay free for the live twin) in ``<root>/<id>/``:

* ``motions.npz``: the interval's world skeletons (``hdt data from-recording REC --start-ns --end-ns``);
* ``adapted/``: ``hdt adapt``'s output folder (the adapted policy, ``results.json``, ``progress.json``);
* ``from_recording.log``, ``adapt.log``: the commands' output.

The stored request moves ``running`` (``detail`` = the stage and fraction, ``result.progress`` =
``progress.json``) -> ``succeeded`` (``result.results`` = ``results.json``) or ``failed`` (``detail`` =
the command's last error line). A run the API's shutdown interrupts is stopped and stored as failed.
"""

from __future__ import annotations

import contextlib
import json
import logging
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hdt_service.api.context import AdaptationBusyError, AdaptationRequestError
from hdt_service.api.store import RecordingRow, Store

log = logging.getLogger("hdt.api.adaptation")
TASK_FLAGS = {"pick_place": "pick-place", "button_press": "button", "drawer_open": "drawer"}
"""The request's task names -> ``hdt adapt --task``."""
POLL_S = 0.5
"""How often a run's ``progress.json`` is copied to the store, seconds."""


def covering_recording(store: Store, request: dict[str, Any]) -> RecordingRow:
    """The indexed recording of the request: ``recording`` (an id) or the newest one covering the whole interval."""
    t0, t1 = int(request["t_start_ns"]), int(request["t_end_ns"])
    ident = request.get("recording")
    rows = store.recordings(limit=1000)
    if ident is not None:
        row = next((r for r in rows if r.id == ident), None)
        if row is None:
            raise AdaptationRequestError(404, f"no indexed recording {ident} (index one: POST "
                                         "/api/v1/history/recordings)")
        if row.t_start_ns > t0 or row.t_end_ns < t1:
            raise AdaptationRequestError(422, f"recording {ident} covers {row.t_start_ns}..{row.t_end_ns} ns, not "
                                         f"the interval {t0}..{t1}")
        return row
    cover = [r for r in rows if r.t_start_ns <= t0 and r.t_end_ns >= t1]
    if not cover:
        raise AdaptationRequestError(404, f"no indexed recording covers {t0}..{t1} ns (index one: POST "
                                     "/api/v1/history/recordings)")
    return cover[0]  # newest first


class SubprocessAdaptation:
    """Starts the adaptation of a stored request as child processes (see the module docstring).

    Args:
        root: folder of the runs (one ``<id>/`` each), e.g. beside the API's store.
        python: the interpreter that runs ``hdt`` (``python -m hdt_service.cli``).
        adapt_args: extra ``hdt adapt`` arguments of every run (e.g. ``--episodes 10``).
        recordings_root: a relative recording path of the index is read from here (default: the
            working directory, as ``hdt`` resolves it).
    """

    def __init__(self, root: Path, python: str = sys.executable, adapt_args: Sequence[str] = (),
                 recordings_root: Path | None = None) -> None:
        self.root, self.python, self.adapt_args = Path(root), python, tuple(adapt_args)
        self.recordings_root = recordings_root
        self._lock = threading.Lock()
        self._running: int | None = None
        self._proc: subprocess.Popen | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> int | None:
        """The id of the request being run, or None."""
        return self._running

    def start(self, ident: int, request: dict[str, Any], store: Store) -> None:
        row = covering_recording(store, request)
        rec = Path(row.path)
        if not rec.is_absolute() and self.recordings_root is not None:
            rec = self.recordings_root / rec
        if not rec.is_file():
            raise AdaptationRequestError(422, f"recording {row.id}: the file {rec} does not exist on the API's machine")
        with self._lock:
            if self._running is not None:
                raise AdaptationBusyError(f"request {self._running}")
            self._running = ident
        out = self.root / str(ident)
        store.update_adaptation(ident, "running", "converting the recorded interval",
                                {"out": str(out), "recording": row.id, "progress": None})
        self._thread = threading.Thread(target=self._run, args=(ident, request, rec, row.id, out, store),
                                        name=f"hdt-adapt-{ident}", daemon=True)  # fmt: skip
        self._thread.start()

    def _command(self, args: list[str], log_path: Path) -> subprocess.Popen:
        f = log_path.open("w")
        try:
            return subprocess.Popen([self.python, "-m", "hdt_service.cli", *args], stdout=f, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL)  # fmt: skip
        finally:
            f.close()  # the child holds its own descriptor

    def _run(self, ident: int, request: dict[str, Any], rec: Path, rec_id: int, out: Path, store: Store) -> None:
        base = {"out": str(out), "recording": rec_id}
        try:
            out.mkdir(parents=True, exist_ok=True)
            motions = out / "motions.npz"
            if not self._step(["data", "from-recording", str(rec), "--out", str(motions), "--start-ns",
                               str(request["t_start_ns"]), "--end-ns", str(request["t_end_ns"])],
                              out / "from_recording.log", ident, store, base, None):  # fmt: skip
                return
            adapted = out / "adapted"
            # the interval's skeletons are this cell's own world skeletons: by default the worker stays where
            # the cameras saw them
            args = ["adapt", "--motions", str(motions), "--task", TASK_FLAGS[request.get("task") or "pick_place"],
                    "--placement", request.get("placement") or "recorded", "--out", str(adapted), "--no-progress",
                    *self.adapt_args]
            if request.get("steps") is not None:
                args += ["--steps", str(request["steps"])]
            if request.get("episodes") is not None:
                args += ["--episodes", str(request["episodes"])]
            if not self._step(args, out / "adapt.log", ident, store, base, adapted / "progress.json"):
                return
            results = json.loads((adapted / "results.json").read_text())
            ctrl = results["adaptation"]["controller"]
            b, a = results["before"]["controllers"][ctrl], results["after"]["controllers"][ctrl]
            store.update_adaptation(ident, "succeeded",
                                    f"{ctrl}: success {b['success_rate']:.1%} -> {a['success_rate']:.1%}, collision "
                                    f"{b['collision_rate']:.1%} -> {a['collision_rate']:.1%} on held-out clips",
                                    {**base, "policy": str(adapted / "policy.zip"), "results": results})  # fmt: skip
        except Exception as e:  # a broken run is a failed request, never a dead API
            log.exception("adaptation %d failed", ident)
            store.update_adaptation(ident, "failed", f"{type(e).__name__}: {e}", base)
        finally:
            with self._lock:
                self._running, self._proc = None, None

    def _step(self, args: list[str], log_path: Path, ident: int, store: Store, base: dict[str, Any],
              progress: Path | None) -> bool:  # fmt: skip
        """Run one command to its end, copying ``progress`` to the store; False (stored as failed) if it fails."""
        proc = self._proc = self._command(args, log_path)
        seen = None
        while proc.poll() is None:
            if self._stop.wait(POLL_S):
                proc.terminate()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(10)
                if proc.poll() is None:
                    proc.kill()
                store.update_adaptation(ident, "failed", "stopped: the API shut down", base)
                return False
            if progress is not None and progress.is_file():
                with contextlib.suppress(OSError, ValueError):
                    doc = json.loads(progress.read_text())
                    if doc != seen:
                        seen = doc
                        store.update_adaptation(ident, "running", f"{doc['stage']} ({doc['fraction']:.0%})",
                                                {**base, "progress": doc})  # fmt: skip
        if proc.returncode != 0:
            lines = [ln for ln in log_path.read_text(errors="replace").splitlines() if ln.strip()]
            err = next((ln for ln in reversed(lines) if ln.startswith("error:")), lines[-1] if lines else "")
            store.update_adaptation(ident, "failed", f"hdt {args[0]} {args[1] if args[0] == 'data' else ''}".strip()
                                    + f" exited {proc.returncode}: {err[:500]}", {**base, "log": str(log_path)})
            return False
        return True

    def recover(self, store: Store) -> int:
        """Store requests left ``running`` by a server that was killed as failed; returns how many."""
        stale = [r for r in store.adaptations(limit=1000) if r.state == "running" and r.id != self._running]
        for r in stale:
            store.update_adaptation(r.id, "failed", "interrupted: the API stopped while it ran", r.result)
        return len(stale)

    def close(self, timeout: float = 15.0) -> None:
        """Stop a running adaptation (its processes) and wait for its thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the running adaptation to end; True if none runs (for tests and shutdown)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self._running is not None:
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True
