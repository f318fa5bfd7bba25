"""Lifter benchmark: the analogue of the AC-HPE paper's Tables 1-3, measured here in one run.

Rows: the shipped AC-HPE DSTformer unpruned, with DADC after block n = 1..4,
with the four other pruners after block 1 (same kept-frame budget), the same
weights streamed causally with cached keys/values (K = 1, 2, 3 staggered
clips), and the two baselines (TCN, MLP). All DSTformer rows share the shipped
weights (trained with random pruning and causal steps, see models/ac-hpe.md).
Columns: params, GFLOPs per clip (all ops and linear layers only), P1/P2 on the
held-out real CMU subjects and the held-out synthetic subjects, CPU ms per
clip and per streamed frame (1 and 2 threads), peak extra memory of one clip.

A second table counts FLOPs and times the MotionBERT-Lite size (dim 256, MLP
ratio 4, depth 5, 8 heads, F = 243; untrained: timing and FLOPs need no
weights) with and without DADC at n = 1, next to the paper's numbers.

    python bench/lifter.py [--quick] [--json PATH]
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import DOCS, REPO, machine_info, markdown_table, parse_args, write_outputs
from hdt_service.metrics.flops import count_flops
from hdt_service.metrics.stats import paired_block_bootstrap
from hdt_service.perception.lifter.causal import DEFAULT_CHUNKS, CausalStream, predict_causal
from hdt_service.perception.lifter.data import Sequence, load_sequences
from hdt_service.perception.lifter.evaluate import clip_input, evaluate
from hdt_service.perception.lifter.lifter import Lifter, PruneSpec
from hdt_service.perception.lifter.model import DSTConfig, DSTformer
from hdt_service.perception.lifter.registry import load_lifter
from hdt_service.perception.lifter.streaming import StreamingLifter

MOCAP = Path(os.environ.get("HDT_MOCAP_DIR", REPO.parent / "shared" / "data" / "mocap_h36m"))
SYNTH = REPO / "runs" / "data" / "synth"
REAL_TEST, SYNTH_TEST = ["T03", "T04"], ["S9", "S11"]
KEEP = 0.2  # the shipped budget (configs/ac_hpe.toml [ship.prune])
CHUNKS = (1, 2, 3)  # causal stream clips (the StreamingLifter default: DEFAULT_CHUNKS)
LITE = DSTConfig(num_frames=243, dim=256, depth=5, heads=8, mlp_ratio=4.0, dim_rep=512)
PAPER = {"full": 131.09, "dadc": 64.33}
HOT_MS = {"full": 1598.0, "hot": 662.0}
LITE_DADC = "Lite DADC n=1, 49/243 kept (20 %, shipped budget)"
CAUSAL_ROW = "causal cached stream, K={k}"
# The paper's protocol for its pruner table: one network per pruner, here each fine-tuned from
# `ac-hpe-full` with only that pruner (hdt_service/perception/lifter/configs/ablation/NAME.toml).
ABLATION = REPO / "models" / "ablation"
ABLATION_PRUNERS = ("dadc", "uniform", "kmeans", "motion", "attention")
ABLATION_ROW = "{p} n=1, own network"


def variants() -> list[tuple[str, Lifter]]:
    """(row name, lifter) for every row of the main table."""
    base = load_lifter("ac-hpe-full")
    rows = [("full (unpruned)", base)]
    rows += [(f"DADC n={n}", base.with_prune(PruneSpec("dadc", n, None, KEEP))) for n in (1, 2, 3, 4)]
    rows += [("DADC n=1 adaptive", base.with_prune(PruneSpec("dadc", 1, None, None)))]
    rows += [(f"{p} n=1", base.with_prune(PruneSpec(p, 1, None, KEEP))) for p in ("uniform", "motion", "attention",
                                                                              "kmeans")]
    rows += [("TCN (VideoPose3D, RF 81)", load_lifter("tcn")), ("MLP (Martinez)", load_lifter("mlp"))]
    return rows


def test_sets(quick: bool) -> dict[str, list[Sequence]]:
    if not MOCAP.is_dir():
        raise SystemExit(f"{MOCAP}: real motion capture not found (set HDT_MOCAP_DIR)")
    if not (SYNTH / "data_3d_h36m.npz").is_file():
        from hdt_service.data.synth import synthesize

        synthesize(seed=0).write(SYNTH, preview=False)  # the set the shipped models trained on
    sets = {"real": load_sequences(MOCAP, REAL_TEST), "synth": load_sequences(SYNTH, SYNTH_TEST)}
    if quick:
        sets = {"real": sets["real"][::4], "synth": sets["synth"][::40]}
    return sets


def ms(fn: Any, reps: int, warm: int = 1) -> float:
    """Median wall milliseconds of ``fn()``."""
    for _ in range(warm):
        fn()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def real_clip(lifter: Lifter, seqs: list[Sequence]) -> torch.Tensor:
    """The first ``clip_len`` frames of a held-out real sequence, ``(1, L, 17, 3)``."""
    x = clip_input(lifter)
    x[0] = torch.from_numpy(seqs[0].inputs[: x.shape[1]])
    return x


def stream_ms(lifter: Lifter, seq: Sequence, lookahead: int, hop: int, frames: int, mode: str = "window",
              chunks: int = DEFAULT_CHUNKS) -> tuple[float, float]:
    """Mean and p99 ms per pushed frame over ``frames`` frames after a full window of warm-up."""
    s = StreamingLifter(lifter, lookahead, hop, mode=mode, chunks=chunks)
    kp = seq.inputs
    for t in range(lifter.clip_len):
        s.push(kp[t % len(kp)])
    times = []
    for t in range(frames):
        t0 = time.perf_counter()
        s.push(kp[(lifter.clip_len + t) % len(kp)])
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.mean(times)), float(np.percentile(times, 99))


def streamed(lf: Lifter, kp: np.ndarray, lookahead: int, hop: int) -> np.ndarray:
    """Every pose a window-mode :class:`StreamingLifter` emits for ``kp``, flushed at the end: ``(T, 17, 3)``."""
    s = StreamingLifter(lf, lookahead, hop, mode="window")
    out = [p for p in (s.push(k) for k in kp) if p is not None] + s.flush()
    return np.stack(out)


def peak_memory_mb(row: str) -> float:
    """Peak RSS growth (MiB) of one clip's forward pass, in a fresh process.

    The child loads the lifter, resets the kernel's peak-RSS mark
    (``/proc/self/clear_refs`` = 5), runs the first forward pass on a synthetic
    clip and reports ``VmHWM - VmRSS before``: activations plus one-time kernel
    set-up (a second pass reuses the allocator's memory and shows ~0).
    """
    code = (
        f"import sys, torch; sys.path.insert(0, {str(REPO)!r}); from bench.lifter import variants, _vm; "
        "from hdt_service.perception.lifter.evaluate import clip_input; torch.set_num_threads(1); "
        f"lf = dict(variants())[{row!r}]; x = clip_input(lf); "
        "x[..., :2] = torch.linspace(-0.5, 0.5, x.shape[1])[None, :, None, None]; x[..., 2] = 1; "
        "f = torch.inference_mode()(lf.forward); "
        "open('/proc/self/clear_refs', 'w').write('5'); b = _vm('VmRSS'); "
        "f(x); print((_vm('VmHWM') - b) / 1024)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    return float(out.stdout.strip().splitlines()[-1])


def _vm(field: str) -> int:
    """A ``/proc/self/status`` memory field in KiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


# Per-frame P1 errors of each (row, set), camera views averaged per take: for the paired intervals.
ERRORS: dict[tuple[str, str], tuple[list[np.ndarray], list[str]]] = {}


def add_accuracy(row: dict[str, Any], lf: Lifter, sets: dict[str, list[Sequence]],
                 predict: Any = None) -> None:
    """P1/P2 columns of ``row`` on every set (``predict``: e.g. the causal stream); keeps the frame errors."""
    for label, seqs in sets.items():
        acc = evaluate(lf, seqs, predict=predict)
        row[f"{label}_P1"], row[f"{label}_P2"] = acc.p1_mm, acc.p2_mm
        if label == "real":
            row["real_P1_body"] = acc.p1_body_mm
        takes: dict[tuple[str, str], list[np.ndarray]] = {}
        for s, e in zip(seqs, acc.frame_errors, strict=True):
            takes.setdefault((s.subject, s.action), []).append(e)
        ERRORS[row["model"], label] = ([np.mean(v, axis=0) for v in takes.values()], [a for _, a in takes])


def paired(a: str, b: str, label: str) -> str:
    """``a`` minus ``b`` on set ``label``, mm, with a 95 % paired block-bootstrap interval (27-frame blocks)."""
    (ea, act), (eb, _) = ERRORS[a, label], ERRORS[b, label]
    return paired_block_bootstrap(ea, eb, act).describe(scale=1e3)


def accuracy_row(name: str, lf: Lifter, sets: dict[str, list[Sequence]]) -> dict[str, Any]:
    """Size, FLOPs of one real clip, kept frames (DSTformer) and accuracy on every set."""
    torch.set_num_threads(2)
    x = real_clip(lf, sets["real"])
    fl = count_flops(lambda: lf.forward(x), lf.net)
    row: dict[str, Any] = {"model": name, "params_M": lf.num_params() / 1e6, "frames_per_clip": lf.clip_len,
                           "GFLOPs": fl.total / 1e9, "GFLOPs_linear": fl.linear / 1e9}
    if lf.can_prune:
        budget = lf.pruner.budget(lf.clip_len) if lf.pruner is not None else lf.clip_len
        row["kept_frames"] = float(budget) if budget is not None else adaptive_kept(lf, sets["real"])
    add_accuracy(row, lf, sets)
    return row


def measure_row(name: str, lf: Lifter, sets: dict[str, list[Sequence]], quick: bool) -> dict[str, Any]:
    """:func:`accuracy_row` plus CPU time per clip and per streamed frame, and peak memory (full run)."""
    row = accuracy_row(name, lf, sets)
    x = real_clip(lf, sets["real"])
    reps, frames = (3, 10) if quick else (15, 60)
    with torch.inference_mode():
        for th in (1, 2):
            torch.set_num_threads(th)
            row[f"ms_clip_{th}t"] = ms(lambda: lf.forward(x), reps)
            row[f"ms_frame_causal_{th}t"], row[f"p99_frame_causal_{th}t"] = stream_ms(lf, sets["real"][0], 0, 1,
                                                                                      frames)
            if lf.supports_window_hop:
                row[f"ms_frame_la4_{th}t"], row[f"p99_frame_la4_{th}t"] = stream_ms(lf, sets["real"][0], 4, 5,
                                                                                  frames)
    if name in ("full (unpruned)", "DADC n=1") and not quick:
        # What the live service emits with its look-ahead-4 window stream (real set only: ~1 pass per 5 frames).
        torch.set_num_threads(2)
        row["real_P1_la4"] = evaluate(lf, sets["real"], predict=lambda kp: streamed(lf, kp, 4, 5)).p1_mm
    if not quick:
        row["peak_MiB"] = peak_memory_mb(name)
    return row


def causal_row(name: str, lf: Lifter, chunks: int, sets: dict[str, list[Sequence]], quick: bool) -> dict[str, Any]:
    """The unpruned weights streamed causally with cached keys/values (:class:`CausalStream`, K = ``chunks``).

    Accuracy from :func:`predict_causal` (what the stream emits, computed offline; the equality is
    tested); GFLOPs_frame = one ``push`` after the first clip filled.
    """
    torch.set_num_threads(2)
    row: dict[str, Any] = {"model": name, "params_M": lf.num_params() / 1e6}
    add_accuracy(row, lf, sets, predict=lambda kp: predict_causal(lf, kp, chunks))
    st = CausalStream(lf, chunks)
    kp = sets["real"][0].inputs
    for t in range(lf.clip_len):
        st.push(kp[t % len(kp)])
    row["GFLOPs_frame"] = count_flops(lambda: st.push(kp[0]), lf.net).total / 1e9
    frames = 10 if quick else 200
    with torch.inference_mode():
        for th in (1, 2):
            torch.set_num_threads(th)
            row[f"ms_frame_causal_{th}t"], row[f"p99_frame_causal_{th}t"] = stream_ms(
                lf, sets["real"][0], 0, 1, frames, mode="cached", chunks=chunks)
    return row


def ablation_rows(sets: dict[str, list[Sequence]]) -> dict[str, dict[str, Any]]:
    """The pruner ablation networks in ``models/ablation``: all of them, or none (with a note when one is missing)."""
    paths = {p: ABLATION / f"{p}.pt" for p in ABLATION_PRUNERS}
    missing = [str(v) for v in paths.values() if not v.is_file()]
    if missing:
        print(f"pruner ablation skipped: {', '.join(missing)} missing (see models/ablation/README.md)")
        return {}
    rows = {}
    for p, path in paths.items():
        name = ABLATION_ROW.format(p=p)
        rows[name] = accuracy_row(name, Lifter.load(path, name=name), sets)  # timing = the shared row's
        print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in rows[name].items()}))
    return rows


def adaptive_kept(lf: Lifter, seqs: list[Sequence]) -> float:
    """Mean number of DADC centres per clip over the held-out real windows."""
    counts = []
    net: DSTformer = lf.net  # type: ignore[assignment]
    n = lf.prune.prune_after if lf.prune else 1

    def hook(_m: Any, _i: Any, out: Any) -> None:
        if len(counts) < 10_000:
            h = out[0]
            counts.extend(lf.pruner.select(h).valid.sum(dim=1).tolist())  # type: ignore[union-attr]

    handle = net.blocks[n - 1].register_forward_hook(hook)
    try:
        for s in seqs:
            lf.predict_sequence(s.inputs)
    finally:
        handle.remove()
    return float(np.mean(counts))


def lite_rows(quick: bool) -> list[dict[str, Any]]:
    """FLOPs and CPU time of MotionBERT-Lite size, unpruned vs DADC n=1 (20 %, 25 % and 1/3 kept)."""
    torch.manual_seed(0)
    net = DSTformer(LITE).eval()
    cfg = asdict(LITE)
    x = torch.randn(1, 243, 17, 3)
    rows = []
    settings = [("Lite unpruned", None), (LITE_DADC, PruneSpec("dadc", 1, None, KEEP)),
                ("Lite DADC n=1, 61/243 kept (25 %)", PruneSpec("dadc", 1, None, 0.25)),
                ("Lite DADC n=1, 81/243 kept (HoT's budget)", PruneSpec("dadc", 1, 81, None))]
    for name, prune in settings:
        lf = Lifter("dstformer", net, cfg, prune)
        fl = count_flops(lambda lf=lf: lf.forward(x), net)
        row = {"model": name, "params_M": lf.num_params() / 1e6, "GFLOPs": fl.total / 1e9,
               "GFLOPs_linear": fl.linear / 1e9, "GFLOPs_attention": fl.attention / 1e9}
        if not quick:
            with torch.inference_mode():
                for th in (1, 2):
                    torch.set_num_threads(th)
                    row[f"ms_clip_{th}t"] = ms(lambda lf=lf: lf.forward(x), 5)
        rows.append(row)
    if not quick:
        # Streaming at F = 81 with the Lite width: a full-window recompute per frame, and the cached stream.
        cfg81 = {**cfg, "num_frames": 81}
        net81 = DSTformer(DSTConfig(**cfg81)).eval()
        kp = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 17, 3)).astype(np.float32)
        seq = Sequence("x", "x", 0, kp, kp)
        for name, prune, mode in (("Lite F=81 unpruned, window streaming", None, "window"),
                                  ("Lite F=81 DADC n=1, window streaming", PruneSpec("dadc", 1, None, KEEP), "window"),
                                  ("Lite F=81 causal cached stream, K=2", None, "cached")):
            lf = Lifter("dstformer", net81, cfg81, prune)
            row = {"model": name}
            with torch.inference_mode():
                for th in (1, 2):
                    torch.set_num_threads(th)
                    row[f"ms_frame_causal_{th}t"], _ = stream_ms(lf, seq, 0, 1, 8 if mode == "window" else 60,
                                                                 mode=mode)
            rows.append(row)
    return rows


def targets(rows: dict[str, dict[str, Any]], lite: dict[str, dict[str, Any]],
            ablation: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    full, dadc = rows["full (unpruned)"], rows["DADC n=1"]
    lf, ld = lite["Lite unpruned"], lite[LITE_DADC]
    out = []

    def add(target: str, measured: str, met: bool) -> None:
        out.append({"target": target, "measured": measured, "met": "yes" if met else "NO"})

    cut = 1 - dadc["GFLOPs"] / full["GFLOPs"]
    add(">= 55 % FLOPs removed (shipped, F=81)", f"{cut:.1%}", cut >= 0.55)
    cut_l = 1 - ld["GFLOPs"] / lf["GFLOPs"]
    add(">= 55 % FLOPs removed (Lite, F=243)", f"{cut_l:.1%}", cut_l >= 0.55)
    for s in ("real", "synth"):
        r = dadc[f"{s}_P1"] / full[f"{s}_P1"] - 1
        add(f"DADC P1 within +1 % of unpruned ({s})", f"{dadc[f'{s}_P1']:.1f} vs {full[f'{s}_P1']:.1f} mm "
            f"({r:+.1%}; DADC - full: {paired('DADC n=1', 'full (unpruned)', s)})", r <= 0.01)
        for other in ("uniform", "kmeans"):
            o = rows[f"{other} n=1"][f"{s}_P1"]
            add(f"DADC at least as accurate as {other} ({s}; shared weights)",
                f"{dadc[f'{s}_P1']:.2f} vs {o:.2f} mm; DADC - {other}: {paired('DADC n=1', f'{other} n=1', s)}",
                dadc[f"{s}_P1"] <= o)
            na, nb = (ABLATION_ROW.format(p=p) for p in ("dadc", other))
            if na in ablation and nb in ablation:
                d, o = ablation[na][f"{s}_P1"], ablation[nb][f"{s}_P1"]
                add(f"DADC at least as accurate as {other} ({s}; own networks, the paper's protocol)",
                    f"{d:.2f} vs {o:.2f} mm; DADC - {other}: {paired(na, nb, s)}", d <= o)
    if "ms_clip_1t" in ld:
        sp = lf["ms_clip_1t"] / ld["ms_clip_1t"]
        add(">= 2.4x faster per clip, Lite F=243, 1 thread", f"{lf['ms_clip_1t']:.0f} -> {ld['ms_clip_1t']:.0f} ms "
            f"({sp:.2f}x)", sp >= 2.4)
    sp = full["ms_clip_1t"] / dadc["ms_clip_1t"]
    add(">= 2.4x faster per clip, shipped F=81, 1 thread", f"{full['ms_clip_1t']:.1f} -> {dadc['ms_clip_1t']:.1f} ms "
        f"({sp:.2f}x)", sp >= 2.4)
    cc = rows[CAUSAL_ROW.format(k=DEFAULT_CHUNKS)]
    c, la = cc["ms_frame_causal_1t"], dadc["ms_frame_la4_1t"]
    add(f"<= 10 ms per streamed frame, 1 core, F=81, causal (cached stream, K={DEFAULT_CHUNKS})",
        f"{c:.1f} ms mean (p99 {cc['p99_frame_causal_1t']:.1f}); window recompute: "
        f"{dadc['ms_frame_causal_1t']:.1f} ms", c <= 10)
    add("<= 10 ms per streamed frame, 1 core, F=81, look-ahead 4 / hop 5", f"{la:.1f} ms mean (p99 "
        f"{dadc['p99_frame_la4_1t']:.1f})", la <= 10)
    for b in ("TCN (VideoPose3D, RF 81)", "MLP (Martinez)"):
        add(f"DADC more accurate than {b.split()[0]} on real held-out", f"{dadc['real_P1']:.1f} vs "
            f"{rows[b]['real_P1']:.1f} mm; DADC - {b.split()[0]}: {paired('DADC n=1', b, 'real')}",
            dadc["real_P1"] < rows[b]["real_P1"])
    return out


LITE_COLS = ["model", "params_M", "GFLOPs", "GFLOPs_linear", "GFLOPs_attention", "ms_clip_1t", "ms_clip_2t",
             "ms_frame_causal_1t", "ms_frame_causal_2t"]
ABLATION_COLS = ["model", "params_M", "kept_frames", "GFLOPs", "real_P1", "real_P2", "real_P1_body", "synth_P1",
                 "synth_P2"]
MAIN_COLS = ["model", "params_M", "kept_frames", "GFLOPs", "GFLOPs_linear", "GFLOPs_frame", "real_P1", "real_P2",
             "real_P1_body", "real_P1_la4", "synth_P1", "synth_P2", "ms_clip_1t", "ms_clip_2t", "ms_frame_causal_1t",
             "ms_frame_causal_2t", "ms_frame_la4_1t", "ms_frame_la4_2t", "peak_MiB"]


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    sets = test_sets(args.quick)
    rows = {}
    for name, lf in variants():
        if args.quick and name not in ("full (unpruned)", "DADC n=1", "uniform n=1", "kmeans n=1",
                                       "TCN (VideoPose3D, RF 81)", "MLP (Martinez)"):
            continue
        rows[name] = measure_row(name, lf, sets, args.quick)
        print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in rows[name].items()}))
        if name == "full (unpruned)":
            for k in CHUNKS if not args.quick else (DEFAULT_CHUNKS,):
                cname = CAUSAL_ROW.format(k=k)
                rows[cname] = causal_row(cname, lf, k, sets, args.quick)
                print(json.dumps({c: (round(v, 2) if isinstance(v, float) else v) for c, v in rows[cname].items()}))
    ablation = ablation_rows(sets)
    lite = {r["model"]: r for r in lite_rows(args.quick)}
    tg = targets(rows, lite, ablation)
    print(markdown_table(list(rows.values()), [c for c in MAIN_COLS if any(c in r for r in rows.values())]))
    if ablation:
        print(markdown_table(list(ablation.values()), ABLATION_COLS))
    print(markdown_table(list(lite.values()), LITE_COLS))
    if tg:
        if args.quick:
            print("(--quick: targets on the subsets only, camera 0 of the real set; not the benchmark's verdict)")
        print(markdown_table(tg))
    frames = {k: sum(len(s.inputs) for s in v) for k, v in sets.items()}
    frames |= {f"{k}_takes": len({(s.subject, s.action) for s in v}) for k, v in sets.items()}
    if not args.quick:
        plot(rows, DOCS / "lifter.png")
    body = render(rows, lite, tg, frames, ablation)
    path = write_outputs("lifter", args, {"rows": rows, "lite": lite, "ablation": ablation, "targets": tg,
                                          "frames": frames}, body,
                         machine_info(("torch", "numpy")))
    if path:
        print(f"wrote {path}")


def plot(rows: dict[str, dict[str, Any]], path: Path) -> None:
    """Accuracy against CPU time: real-held-out P1 vs ms per clip and per streamed frame, 1 thread."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, col, title in ((axes[0], "ms_clip_1t", "one clip (F = 81 frames -> 81 poses; TCN/MLP: 1 pose)"),
                           (axes[1], "ms_frame_causal_1t", "one streamed frame, look-ahead 0")):
        for name, r in rows.items():
            if col not in r or "real_P1" not in r:
                continue
            kind = "o" if name.startswith(("full", "DADC")) else ("s" if name.startswith("causal") else "^")
            ax.scatter(r[col], r["real_P1"], marker=kind)
            ax.annotate(name, (r[col], r["real_P1"]), fontsize=7, xytext=(3, 2), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_xlabel(f"CPU ms, 1 thread: {title}")
        ax.grid(alpha=0.3)
    axes[1].axvline(10, color="grey", ls="--", lw=0.8)
    axes[0].set_ylabel("P1 MPJPE, held-out real CMU subjects (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render(rows: dict[str, Any], lite: dict[str, Any], tg: list[dict[str, Any]], frames: dict[str, int],
           ablation: dict[str, Any]) -> str:
    cols = [c for c in MAIN_COLS if any(c in r for r in rows.values())]
    ld = lite.get(LITE_DADC, {})
    kept = PruneSpec("dadc", 1, None, KEEP).build().budget(81)
    lf = lite.get("Lite unpruned", {})
    return "\n".join([
        "The DSTformer rows of the main table share one set of weights (`models/ac-hpe-full.pt` = "
        "`models/ac-hpe.pt`, dim 64, depth 5, F = 81; trained with random pruning and causal steps, see "
        "`models/ac-hpe.md`); only the pruning or the streaming changes. "
        f"The budget is {KEEP:.0%} of the frames ({kept} of 81) after block n; \"adaptive\" keeps exactly each "
        "clip's DADC centres (`kept_frames` = their mean). \"causal cached stream, K=k\": the unpruned weights run "
        "causally, one frame at a time with per-layer key/value caches and k staggered clips "
        "(`hdt_service/perception/lifter/causal.py`); its accuracy is what the live stream emits (each pose from "
        "past frames only), GFLOPs_frame the work of one frame. TCN and MLP are the shipped baselines. "
        f"Accuracy: mean over actions, mm, clean ground-truth 2D; `real` = held-out CMU subjects {REAL_TEST} "
        f"({frames['real']} frames x views), `synth` = held-out synthetic subjects {SYNTH_TEST} "
        f"({frames['synth']} frames x views); `real_P1_body` leaves out Neck/Nose and Head (their CMU definition "
        "differs); `real_P1_la4` = what the window stream with look-ahead 4, hop 5 emits (`hdt serve "
        "perception --lookahead 4`). GFLOPs: one forward pass on one clip (TCN: 81 frames -> 1 pose, MLP: 1 frame), "
        "torch.utils.flop_counter under the math SDPA backend (attention counted), `_linear` = nn.Linear only. "
        "ms_clip: median wall time of that forward pass, batch 1, 1 and 2 threads. ms_frame: mean wall time of "
        "`StreamingLifter.push` per frame on a held-out real sequence: `causal` = look-ahead 0 (for the causal "
        "rows the cached stream, for the others one full-window forward pass per frame), `la4` = look-ahead 4 "
        "frames, hop 5 (one forward pass per 5 frames). peak_MiB: growth of the "
        "peak RSS (VmHWM) over the RSS before the first forward pass on one clip, in a fresh process (activations plus "
        "one-time kernel set-up).",
        "", markdown_table(list(rows.values()), cols), "", "![P1 against CPU time](lifter.png)", "",
        "## Pruner ablation, one network per pruner (the paper's protocol)", "",
        "The rows above compare frame-selection rules on one shared network. The paper instead trains one network "
        "per pruner. Here each of these starts from the shipped `ac-hpe-full` weights and is fine-tuned with "
        "every step pruned by its own rule, after block 1 at the shipped budget "
        f"({kept} of 81 frames). The five runs differ only in the pruner: same seed, batches, augmentation, "
        "steps and learning rate (`hdt train lifter --config "
        "hdt_service/perception/lifter/configs/ablation/NAME.toml`; cards in `models/ablation/`). "
        "The starting weights ran DADC after block 1 in 29 % of their steps and uniform or k-means after block 1 "
        "in 1.2 and 1.4 % (replaying the training run's draws), a head start for DADC that the fine-tune is "
        "meant to even out.", "",
        markdown_table(list(ablation.values()), ABLATION_COLS) if ablation else
        "(skipped: the ablation weights in `models/ablation/` are missing)", "",
        "## MotionBERT-Lite size (untrained; FLOPs and time need no weights)", "",
        f"Paper (linear layers only): MotionBERT {PAPER['full']} GFLOPs -> AC-HPE DADC {PAPER['dadc']} GFLOPs. "
        f"Measured here, linear only: {lf.get('GFLOPs_linear', float('nan')):.2f} -> "
        f"{ld.get('GFLOPs_linear', float('nan')):.2f}; with attention: {lf.get('GFLOPs', float('nan')):.2f} -> "
        f"{ld.get('GFLOPs', float('nan')):.2f}. HoT on this machine kind (from the issue): {HOT_MS['full']:.0f} -> "
        f"{HOT_MS['hot']:.0f} ms per 243-frame clip on one core (142.1 -> 66.9 GFLOPs).", "",
        markdown_table(list(lite.values()), LITE_COLS),
        "## Targets", "", markdown_table(tg),
        "Clip timings are medians of repeated passes; single rows can still be disturbed by other work on the "
        "machine.", "",
        "## Notes on the method", "",
        "- DADC follows DESIGN.md's equations 1-11 on the block-n tokens averaged over joints (one feature per "
        "frame), with two documented readings: eq 10 (outliers) is evaluated on the density of eq 4, because on "
        "the product of eq 7 it flags every non-centre (the densest frame holds both maxima); a clip with no frame "
        "passing eq 9 keeps its densest frame. With a budget f the centres are kept by rank of density x delta, "
        "filled with non-outliers by the same rank, outliers last (`hdt_service/perception/lifter/dadc.py`).",
        "- Token recovery: per joint, the un-pruned block-n tokens of all F frames are the queries and the kept "
        "final tokens the keys/values of one pre-norm cross attention with a residual (HoT's token-recovering "
        "attention), before the regression head. No MLP after it: on all 243 frames of the Lite size it would "
        "cost 4.3 GFLOPs.",
        "- One set of weights serves every row: training drew per step causal attention, unpruned (25 %), else "
        "no pruning (30 % of the rest), DADC after block 1 (35 %) or a random pruner after a random block 1-4 "
        "(35 %). The paper trains one network per row; the main table therefore compares the frame-selection rules "
        "on the same network, and the pruner ablation table above compares separately trained ones.",
        "- Intervals (targets table): the difference of two rows' P1 on the same frames, with a 95 % paired "
        "block bootstrap (camera views averaged per take, 27-frame blocks resampled within each action, "
        "`hdt_service/metrics/stats.py`). They measure how much the difference moves over these frames, not "
        f"over new subjects: the real held-out set is {frames['real_takes']} takes ({frames['real']} frames x views).",
        "- Streaming (`StreamingLifter`): bidirectional temporal attention and window-relative position "
        "embedding make every window a full recompute; the head and recovery run for the needed frames only, "
        "and `hop` frames are served per forward pass when the look-ahead allows it (latency between "
        "look-ahead - hop + 1 and look-ahead frames). Causal (look-ahead 0) streaming instead masks the "
        "temporal attention, so a new frame never changes what was computed for earlier ones: each layer keeps "
        "its keys and values, and a frame costs its own 17 tokens through the network. The absolute position "
        "embedding keeps a clip from sliding, so K clips staggered by F/K frames run side by side (one batched "
        "step) and the one with the most past context serves: at least F - F/K frames after the first F.",
        "",
        "The data used in this project was obtained from mocap.cs.cmu.edu. The database was created with funding "
        "from NSF EIA-0196217.", "",
        "## Generalisation to unseen people and cameras (issue 15)", "",
        "This page measures the issue-13 question (pruning, FLOPs, CPU time) on the subjects those models were "
        "tuned on. Accuracy on people no model trained on or was chosen on, per camera (with the spread over the "
        "four cameras), per action group, with detector-style noise on the 2D, under virtual cameras at 0-60 "
        "degrees of elevation, and the causal stream's time per frame before and after its rewrite, are in "
        "[`lifter_generalisation.md`](lifter_generalisation.md) (`python bench/lifter_generalisation.py`).", "",
    ])


if __name__ == "__main__":
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    main()
