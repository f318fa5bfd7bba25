"""``hdt eval ...`` commands."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

if TYPE_CHECKING:  # imported lazily at run time: every `hdt` command loads this module
    from collections.abc import Callable

    import numpy as np

    from hdt_service.perception.lifter.lifter import Lifter

app = typer.Typer(no_args_is_help=True)


def _fail(message: str) -> typer.BadParameter:
    """The usage error the caller raises: ``hdt`` prints it as one ``error:`` line and exits 2."""
    return typer.BadParameter(" ".join(str(message).split()))


def _ints(value: str, option: str) -> list[int]:
    try:
        out = [int(v) for v in value.split(",") if v.strip()]
    except ValueError:
        raise _fail(f"{option} must be comma-separated integers, got {value!r}") from None
    if not out:
        raise _fail(f"{option} is empty")
    return out


@app.command("h36m")
def h36m(
    data_3d: Path = typer.Option(..., "--data-3d", help="Ground truth: data_3d_h36m.npz (world metres)."),
    data_2d: Path | None = typer.Option(None, "--data-2d", help="2D keypoints (needed with --model)."),
    subjects: str = typer.Option("S9,S11", "--subjects", help="Comma-separated evaluation subjects."),
    cameras: str = typer.Option("0,1,2,3", "--cameras", help="Camera indices to evaluate (with --model)."),
    cameras_file: Path | None = typer.Option(None, "--cameras-file", help="Cameras JSON (default: built-in)."),
    model: str | None = typer.Option(None, "--model", help="Lifter name or checkpoint path."),
    predictions: Path | None = typer.Option(None, "--predictions", help="npz with positions_3d, world frame."),
    out: Path = typer.Option(..., "--out", help="Output folder for results.json/.csv and per_action.png."),
    causal: bool = typer.Option(False, "--causal", help="With --model: lift as the live causal stream does "
                                "(DSTformer trained with causal steps, cached keys/values, no look-ahead)."),
    chunks: int = typer.Option(1, "--chunks", min=1, help="With --causal: staggered causal clips (the stream's "
                               "default: 1)."),
    flip: bool = typer.Option(False, "--flip", help="With --model: average with the prediction on the left-right "
                              "mirrored 2D (test-time augmentation, as MotionBERT reports; twice the compute)."),
    noise: str | None = typer.Option(None, "--noise", help="With --model: detector-style noise on the 2D first, "
                                     "e.g. drop=0.2,jitter=3 (fraction of joints dropped as x = y = 0, "
                                     "confidence 0; pixel jitter std; optional swap=P left/right swaps per limb "
                                     "and frame, seed=N; fixed seed 0 by default)."),
    pose_prior: str = typer.Option("none", "--pose-prior", help="With --model: show missing joints at this 2D "
                                   "pose prior's estimate (a name in models/, e.g. pose_prior, as the perception "
                                   "service does, or an .npz path) instead of masked (none: the lifter alone, as "
                                   "trained)."),
) -> None:
    """Score 3D poses on a Human3.6M-format set: P1 (MPJPE), P2 (P-MPJPE), N-MPJPE, MPJVE per action.

    Either --predictions (world frame of --data-3d) or --model (a lifter run on each selected
    camera's 2D, scored in that camera's frame). All errors are root-relative (pelvis).
    --causal scores what the live causal stream emits (each frame from past frames only).
    """
    from rich.console import Console

    from hdt_service.data.h36m import H36MFormatError, load_2d, load_3d
    from hdt_service.data.outputs import OutputFolderError
    from hdt_service.eval import h36m as ev
    from hdt_service.eval.inputs import describe_inputs, load_predictions
    from hdt_service.eval.report import table, write_report
    from hdt_service.perception.lifter.pose_prior import PosePriorError, load_pose_prior
    from hdt_service.skeleton.camera import CameraFileError, h36m_cameras, load_cameras

    if (model is None) == (predictions is None):
        raise _fail("give exactly one of --model or --predictions")
    if causal and model is None:
        raise _fail("--causal needs --model (it changes how the lifter runs)")
    if flip and model is None:
        raise _fail("--flip needs --model (it changes how the lifter runs)")
    if noise is not None and model is None:
        raise _fail("--noise needs --model (it changes the lifter's 2D input)")
    subj = [s.strip() for s in subjects.split(",") if s.strip()]
    if not subj:
        raise _fail("--subjects is empty")
    cams = _ints(cameras, "--cameras")
    if pose_prior != "none" and model is None:
        raise _fail("--pose-prior needs --model (it changes the lifter's 2D input)")
    try:
        noise_2d = ev.parse_noise(noise) if noise is not None else None
        prior = load_pose_prior(pose_prior)
    except (ev.EvalError, PosePriorError) as e:
        raise _fail(str(e)) from None
    try:
        gt = load_3d(data_3d)
        ev.check_subjects(gt, subj, str(data_3d))
        rig = load_cameras(cameras_file) if cameras_file is not None else None
        d2 = load_2d(data_2d) if data_2d is not None else None
        if d2 is not None:
            for s in subj:
                if d2.positions.get(s):
                    views = len(next(iter(d2.positions[s].values())))
                    ev.check_camera_indices(cams, views, f"{data_2d} (subject {s})")
        known = rig if rig is not None else h36m_cameras()
        for s in subj:  # subjects without calibration are only an error where cameras are used (--model)
            if s in known:
                source = cameras_file if rig is not None else "the built-in Human3.6M calibration"
                ev.check_camera_indices(cams, len(known[s]), f"{source} (subject {s})")
        if predictions is not None:
            pred = load_predictions(predictions, subj)
            clips = ev.score_predictions(gt, pred, subj, str(data_3d), str(predictions), progress=True)
            frame = "world frame of --data-3d (root-relative)"
        else:
            if d2 is None:
                raise _fail("--model needs --data-2d (the 2D keypoints the lifter lifts)")
            lifter = _load_lifter(model)
            run = _causal_runner(lifter, model, chunks) if causal else lifter
            if flip:
                from hdt_service.perception.lifter.lifter import flip_averaged

                run = flip_averaged(getattr(run, "predict_sequence", run))
            clips = ev.score_lifter(gt, d2, rig, subj, cams, run, str(data_3d), str(data_2d), progress=True,
                                    noise=noise_2d, pose_prior=prior)
            frame = "each camera's frame (root-relative)"
    except (H36MFormatError, CameraFileError, ev.EvalError) as e:
        raise _fail(str(e)) from None
    except ValueError as e:  # e.g. the lifter refusing its input (LifterError)
        raise _fail(f"{type(e).__name__}: {e}") from None
    per_action, mean = ev.aggregate(clips)
    model_path, model_info = _model_file_and_info(lifter) if model is not None else (None, None)
    inputs = describe_inputs(
        {"data_3d": data_3d, "data_2d": data_2d, "cameras_file": cameras_file, "predictions": predictions,
         "model_file": model_path},
        model=model, model_info=model_info, subjects=subj, cameras=cams if model is not None else None,
        inference=None if model is None else (
            (f"causal stream, cached keys/values, K = {chunks} staggered clip(s)" if causal else "offline clips")
            + (", flip-averaged (test-time augmentation)" if flip else "")
            + (f"; {noise_2d.describe()}" if noise_2d is not None else "")
            + (f"; missing joints shown at the 2D pose prior {pose_prior!r}" if prior is not None else "")),
        scored_in=frame, root_joint="pelvis (H36M-17 joint 0)",
        mpjve_units="mm per frame at the 3D file's frame rate (50 Hz for Human3.6M)",
        aggregation="per action group (name before the first space): mean over all frames of its clips; "
                    "mean: unweighted mean over action groups",
        clips=len(clips), frames=sum(c.frames for c in clips),
    )
    result = ev.EvalResult(per_action=per_action, mean=mean, inputs=inputs)
    title = f"hdt eval h36m: {model or predictions.name} on {', '.join(subj)}"  # type: ignore[union-attr]
    try:
        paths = write_report(result, out, title)
    except OutputFolderError as e:  # --out names a file: one line, no traceback
        raise _fail(str(e)) from None
    console = Console()
    console.print(table(result, title))
    if model_info is not None:
        prune = model_info["prune"]
        console.print(f"  {model}: {model_info['kind']}, {model_info['params'] / 1e6:.2f} M parameters, "
                      f"{model_info['gflops_per_clip']:.3f} GFLOPs per {model_info['clip_frames']}-frame clip, "
                      + (f"{prune['pruner']} pruning after block {prune['prune_after']} (frames kept: "
                         f"{model_info['kept_frames'] or 'adaptive'})" if prune else "unpruned"))
    for p in paths:
        console.print(f"  wrote {p}")


@app.command("planner")
def planner(
    task: str = typer.Option(..., "--task", help="pick-place, button or drawer."),
    episodes: int = typer.Option(1000, "--episodes", min=1, help="Episodes per controller."),
    controllers: str = typer.Option("mpc,ppo,switcher,hybrid", "--controllers",
                                    help="Comma-separated: mpc, ppo, switcher, hybrid, scripted, standing, random, "
                                    "reckless."),
    seed: int = typer.Option(0, "--seed", min=0, help="First episode seed: every controller runs seeds S..S+N-1."),
    human: str = typer.Option("hmm", "--human", help="Worker: hmm, mocap (recorded HRC motions, or the file in "
                              "HDT_HRC_MOTIONS), mocap:FILE.npz (a Human3.6M-format 3D file, placed at the bench), "
                              "recorded:FILE.npz (world skeletons of this cell replayed where they were: "
                              "hdt data from-recording of a bus recording) or erratic."),
    ssm: str = typer.Option("on", "--ssm", help="on: every controller's output passes the ISO/TS 15066 separation "
                            "limit last; off: the raw controllers."),
    workers: int = typer.Option(1, "--workers", min=1, help="Parallel processes running the episodes."),
    policy: Path | None = typer.Option(None, "--policy", help="A policy folder or its policy.zip (hdt train policy, "
                                       "hdt adapt): a residual one runs as the hybrid and the switcher's near side, "
                                       "a plain one as ppo and the switcher's near side (default: the shipped ones)."),
    hybrid_policy: Path | None = typer.Option(None, "--hybrid-policy", help="Hybrid policy folder (default: "
                                              "the shipped one)."),
    mpc: list[str] = typer.Option([], "--mpc", help="KEY=VALUE, repeatable: an MPC setting (MPCConfig: q_pos, "
                                  "w_path, path_fade_m, r_joint, horizon, ...) wherever an MPC runs, e.g. "
                                  "--mpc w_path=0."),
    out: Path = typer.Option(..., "--out", help="Output folder: results.json, episodes.csv, comparison.png."),
) -> None:
    """Evaluate controllers on the same seeded episodes: success, collision, overtime, separation, decision time.

    Rates are fractions of the episodes; a collision is a contact with a moving robot (contacts with a
    stopped robot are counted apart); protective_stop_rate is the fraction of control steps held by
    the separation limit; decision times are percentiles over all steps (hdt_service/eval/planner.py).
    """
    import time

    from rich.console import Console
    from tqdm import tqdm

    from hdt_service.data.outputs import OutputFolderError, output_folder
    from hdt_service.eval import planner as pe
    from hdt_service.eval.planner_report import table, write_report

    if ssm not in ("on", "off"):
        raise _fail(f"--ssm must be on or off, got {ssm!r}")
    try:
        ev = pe.PlannerEval(pe.parse_task(task), pe.parse_controllers(controllers), episodes, seed,
                            pe.parse_human(human), ssm == "on", str(policy) if policy else None,
                            str(hybrid_policy) if hybrid_policy else None, mpc=pe.parse_mpc(mpc))
        output_folder(out)
        t0 = time.perf_counter()
        built = pe.build_all(ev)  # every error before the progress bar
        with tqdm(total=episodes * len(ev.controllers), desc="episodes", unit="ep") as bar:
            results = pe.run(ev, workers, progress=bar.update, built=built)
        wall_s = time.perf_counter() - t0
    except (pe.PlannerEvalError, OutputFolderError) as e:
        raise _fail(str(e)) from None
    except (ValueError, OSError) as e:  # a missing policy (PolicyError), an unreadable worker file
        raise _fail(f"{type(e).__name__}: {e}") from None
    summary = pe.results_dict(ev, task, results)
    paths = write_report(summary, results, out)
    console = Console()
    console.print(table(summary))
    console.print(f"  {episodes * len(ev.controllers)} episodes in {wall_s:.1f} s with {workers} worker(s)")
    for p in paths:
        console.print(f"  wrote {p}")


def _causal_runner(lifter: Lifter, model: str, chunks: int) -> Callable[[np.ndarray], np.ndarray]:
    """``keypoints -> poses`` as :class:`~hdt_service.perception.lifter.causal.CausalStream` emits them."""
    from hdt_service.perception.lifter.causal import predict_causal

    if not lifter.supports_cached_stream or not lifter.trained_causal:
        raise _fail(f"--causal: {model} is not a DSTformer trained with causal steps (p_causal > 0)")
    return lambda kp: predict_causal(lifter, kp, chunks)


def _model_file_and_info(lifter: Any) -> tuple[Path | None, dict[str, Any] | None]:
    """The weights file (for its sha256) and ``inputs.model_info``: size, pruning and FLOPs of one clip.

    FLOPs are counted (``torch.utils.flop_counter``, attention included) for one offline forward pass on
    one clip of ``clip_frames`` frames, whatever ``--causal`` says. Not a :class:`Lifter` (a stand-in): none.
    """
    from hdt_service.perception.lifter.evaluate import clip_flops
    from hdt_service.perception.lifter.lifter import Lifter
    from hdt_service.perception.lifter.registry import checkpoint_path

    if not isinstance(lifter, Lifter):
        return None, None
    fl = clip_flops(lifter)
    info = {"kind": lifter.kind, "params": lifter.num_params(), "clip_frames": lifter.clip_len,
            "prune": asdict(lifter.prune) if lifter.prune else None,
            "kept_frames": lifter.pruner.budget(lifter.clip_len) if lifter.pruner else lifter.clip_len,
            "gflops_per_clip": fl["total"] / 1e9,
            "gflops_linear_per_clip": fl["linear"] / 1e9, "gflops_attention_per_clip": fl["attention"] / 1e9,
            "flops_counted": "one offline forward pass on one clip (torch.utils.flop_counter, attention included)"}
    return checkpoint_path(lifter.name), info


def _load_lifter(model: str):  # -> Lifter (imported lazily: torch)
    try:
        from hdt_service.perception.lifter.registry import load_lifter
    except ImportError as e:
        raise _fail(f"--model {model}: no lifter available in this installation ({e})") from None
    try:
        return load_lifter(model)
    except (ValueError, KeyError, OSError, RuntimeError) as e:
        raise _fail(f"--model {model}: {e}") from None
