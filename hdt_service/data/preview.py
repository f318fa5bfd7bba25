"""``preview.png`` of a synthetic set: a few frames of one subject in 3D and in one camera view."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hdt_service.data.h36m import Positions2D, Positions3D
from hdt_service.skeleton.camera import CameraRig
from hdt_service.skeleton.layouts import H36M17


def _bone_colours() -> list[str]:
    left, right = set(H36M17.left), set(H36M17.right)
    return ["tab:blue" if c in left else "tab:red" if c in right else "0.3" for _, c in H36M17.bones()]


def write_preview(positions_3d: Positions3D, positions_2d: Positions2D, cameras: CameraRig, path: str | Path,
                  columns: int = 4, camera: int = 0) -> None:
    """Write a PNG of up to ``columns`` takes of the first subject: top row 3D, bottom row camera pixels.

    Args:
        positions_3d: ``{subject: {take: (T, 17, 3)}}`` world metres, z-up.
        positions_2d: ``{subject: {take: [per camera (T, 17, 2) pixels]}}``.
        cameras: the cameras of each subject (pixel limits and id of camera ``camera``).
        path: the PNG file written.
        columns: most takes shown; picked evenly from the sorted take names.
        camera: index of the camera whose pixels are drawn.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    subject = sorted(positions_3d)[0]
    takes = sorted(positions_3d[subject])
    picks = [takes[i] for i in np.linspace(0, len(takes) - 1, min(columns, len(takes))).round().astype(int)]
    cam = cameras[subject][camera]
    colours = _bone_colours()
    fig = plt.figure(figsize=(3.2 * len(picks), 6.4))
    for k, take in enumerate(picks):
        clip = positions_3d[subject][take]
        frames = np.linspace(0, len(clip) - 1, 3).round().astype(int)
        ax = fig.add_subplot(2, len(picks), k + 1, projection="3d")
        px_ax = fig.add_subplot(2, len(picks), len(picks) + k + 1)
        for n, f in enumerate(frames):
            alpha = 0.35 + 0.65 * n / max(len(frames) - 1, 1)
            j = clip[f]
            px = positions_2d[subject][take][camera][f]
            for (p, c), col in zip(H36M17.bones(), colours, strict=True):
                ax.plot(*zip(j[p], j[c], strict=True), color=col, alpha=alpha, lw=1.5)
                px_ax.plot([px[p, 0], px[c, 0]], [px[p, 1], px[c, 1]], color=col, alpha=alpha, lw=1.5)
        mid = clip[:, 0].mean(axis=0)
        ax.set_xlim(mid[0] - 1, mid[0] + 1)
        ax.set_ylim(mid[1] - 1, mid[1] + 1)
        ax.set_zlim(0, 2)
        ax.set_box_aspect((1, 1, 1))
        ax.set_title(f"{subject} {take!r}", fontsize=9)
        ax.tick_params(labelsize=6)
        px_ax.set_xlim(0, cam.res_w)
        px_ax.set_ylim(cam.res_h, 0)
        px_ax.set_aspect("equal")
        px_ax.set_title(f"camera {cam.id} (pixels)", fontsize=8)
        px_ax.tick_params(labelsize=6)
    fig.suptitle("hdt data synth: 3 frames per take (faint = earlier); blue = left, red = right", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
