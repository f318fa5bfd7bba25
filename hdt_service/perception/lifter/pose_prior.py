"""A Gaussian shape prior of 2D poses: where a joint the detector missed most likely is, given the others.

Why: the lifters are trained with dropped joints (bursts of a few frames, masked as ``(0, 0, 0)``), and
they cope with those (20 % dropped at random: P1 +3 %). A joint that stays missing for longer (the
eyes of a worker seen from behind, so no H36M head; ankles behind a bench; a wrist out of frame)
is another matter: on the shipped ``ac-hpe``'s validation subjects (T05, T08, four cameras, offline
lifting), a joint masked for a whole clip lands 0.38-0.74 m from the truth (head, nose, right ankle,
wrists), and P1 rises by 65 % with the head missing, 59 % with the right ankle, 34 % with the left
wrist, 164 % with the pelvis, 216 % with both knees and ankles, and 140 % with 20 % of the joints missing
in 0.5 s bursts. Shown this prior's estimate instead (at :data:`FILL_CONFIDENCE`), the same network loses
0.7, 6.0, 5.6, 0.2, 47.8 and 24.3 % (20 % at random: 2.5 % against 3.3 % masked).
``bench/perception.py`` measures it in the service's path on the test subjects.

The model: 2D poses (the lifter's normalised screen x, y of all 17 joints), each centred on its joint
centroid and divided by its RMS radius, are a Gaussian ``N(mean, C)`` over the 34 coordinates, fitted
on the lifters' training subjects' ground-truth 2D (:func:`fit_pose_prior`, ``hdt train pose-prior``).
For one frame, the observed joints are explained as ``x = a * mean + t + d`` (size ``a``, translation
``t``, shape deviation ``d ~ N(0, C)``, observation noise :data:`NOISE_VAR`), and the missing joints are
read off the MAP estimate: closed form, any subset of joints, ~31 us a frame here once a missing
pattern's operators are built (:meth:`PosePrior._operators`). A first version conditioned the Gaussian
on the observed joints normalised by a size and place fitted to the mean pose; it leaned on the
normalisation's exact constraint (the centroid is 0, so a missing joint is minus the sum of the others)
and carried every error of that fit into the missing joint (on the validation subjects: head +7.2 %,
left wrist +19.6 %, bursts +42.2 % at confidence 0.6, against +0.9, +6.7, +29.2 % for this model at the
same confidence). This is the missing-marker fill of motion capture (a PPCA with all components); no
library we use has it, and it is a few lines of numpy.

The imputed joints stay *reported* missing (the service's ``missing`` flags and confidence 0 on the
bus); only the lifter's input changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

FILL_CONFIDENCE = 1.0
"""Confidence the lifter sees on an imputed joint. Chosen on the validation subjects (T05, T08; four
cameras; shipped ``ac-hpe``; offline lifting; one-off sweeps of this module, not kept): P1 change against
clean 2D at fill confidence 0.3 / 0.6 / 0.8 / 1.0 with the head missing +1.6 / +0.9 / +1.0 / +0.7 %, the
right ankle +20.3 / +14.8 / +10.2 / +6.0 %, the left wrist +8.1 / +6.7 / +6.1 / +5.6 %, the pelvis
+11.7 / +0.7 / +0.3 / +0.2 %, both knees and ankles +110.1 / +75.4 / +54.1 / +47.8 %, 20 % of the
joints at random +1.7 / +0.9 / +0.9 / +2.5 %, 20 % in 0.5 s bursts +37.5 / +29.2 / +24.6 / +24.3 %
(masked: +65.3, +58.9, +34.3, +163.8, +216.2, +3.3, +140.2 %). 1.0 is best in all but the random drops,
which are short and which the hold covers in the service; long gaps are the ones real detectors make."""

NOISE_VAR = 1e-4
"""Variance of an observed joint about the prior's shape, in units of the pose's RMS radius squared (a
standard deviation of 1 % of the body's size). Chosen on the validation subjects with 0.001 beside it, at
fill confidence 0.6 (P1 change at these two: head missing +0.9 / +1.3 %, left wrist +6.7 / +6.9 %, pelvis
+0.7 / +1.5 %, knees and ankles +75.4 / +74.9 %, 20 % at random +0.9 / +0.7 %, 20 % in 0.5 s bursts
+29.2 / +30.1 %); keeping 12, 20 or 28 of the 31 non-degenerate components instead of all was no better
(head +2.4 / +1.4 / +0.8 %, pelvis +8.0 / +3.5 / +0.8 %, bursts +31.8 / +30.4 / +29.3 %)."""

MIN_OBSERVED = 4
"""Fewer observed joints than this give no imputation (the similarity is not determined well): masked."""


class PosePriorError(ValueError):
    """A prior file that cannot be used (missing, wrong arrays, not a covariance)."""


@dataclass(frozen=True, eq=False)
class PosePrior:
    """The fitted prior: ``mean (34,)`` and ``cov (34, 34)`` of normalised 2D poses (joint-major x, y).

    Attributes:
        mean: mean normalised pose (centroid 0, RMS radius 1), H36M-17 order, x0, y0, x1, ...
        cov: its covariance (with the ridge of the fit), symmetric positive definite.
        frames: how many frames it was fitted on.
    """

    mean: np.ndarray
    cov: np.ndarray
    frames: int

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean, dtype=np.float64)
        cov = np.asarray(self.cov, dtype=np.float64)
        if mean.shape != (34,) or cov.shape != (34, 34):
            raise PosePriorError(f"a pose prior needs mean (34,) and cov (34, 34), got {mean.shape} and {cov.shape}")
        if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
            raise PosePriorError("pose prior holds non-finite numbers")
        if not np.allclose(cov, cov.T, atol=1e-9):
            raise PosePriorError("pose prior covariance is not symmetric")
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError as e:
            raise PosePriorError("pose prior covariance is not positive definite") from e
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)
        object.__setattr__(self, "_cache", {})

    def save(self, path: str | Path) -> None:
        """Write ``path`` (npz: mean, cov, frames)."""
        np.savez(path, mean=self.mean, cov=self.cov, frames=np.int64(self.frames))

    @classmethod
    def load(cls, path: str | Path) -> PosePrior:
        """Read a prior written by :meth:`save`; :class:`PosePriorError` naming the file otherwise."""
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as d:
                return cls(d["mean"], d["cov"], int(d["frames"]))
        except (OSError, KeyError, ValueError) as e:
            if isinstance(e, PosePriorError):
                raise PosePriorError(f"{p}: {e}") from e
            raise PosePriorError(f"{p}: not a pose prior file ({e})") from e

    def impute(self, frames: np.ndarray, missing: np.ndarray, confidence: float = FILL_CONFIDENCE) -> np.ndarray:
        """A copy of ``frames (..., 17, 3)`` (normalised screen x, y, confidence) with the ``missing (..., 17)``
        joints at the prior's conditional mean and ``confidence``.

        A frame with fewer than :data:`MIN_OBSERVED` observed joints keeps its missing joints masked
        (``(0, 0, 0)``, :func:`~hdt_service.perception.lifter.masking.mask_missing`'s convention). Observed
        joints are returned unchanged; a joint whose x, y or confidence is not finite counts as missing.
        """
        out = np.array(frames, dtype=np.float32, copy=True)
        miss = np.asarray(missing, dtype=bool)
        if out.shape[-2:] != (17, 3) or miss.shape != out.shape[:-1]:
            raise ValueError(f"frames must be (..., 17, 3) with missing (..., 17); got {out.shape} and {miss.shape}")
        miss = miss | ~np.isfinite(out).all(axis=-1)
        flat, fmiss = out.reshape(-1, 17, 3), miss.reshape(-1, 17)
        for i in np.flatnonzero(fmiss.any(axis=1)):
            m = fmiss[i]
            if (~m).sum() < MIN_OBSERVED:
                flat[i, m] = 0.0
                continue
            flat[i, m, :2] = self._conditional(flat[i, :, :2].astype(np.float64), m)
            flat[i, m, 2] = confidence
        return out

    def _conditional(self, xy: np.ndarray, m: np.ndarray) -> np.ndarray:
        """``(n_missing, 2)``: the missing joints of one frame ``xy (17, 2)`` from its observed ones.

        The model: ``x = a * mean + t + d`` with ``d ~ N(0, C)`` (the shape's deviation, in the frame's own
        units) and the observed coordinates seen with noise of variance :data:`NOISE_VAR` (both scale with
        the person's size in the image, so their ratio does not depend on it). Its MAP estimate in closed
        form: ``(a, t)`` by generalised least squares on the observed coordinates, weighted by
        ``K = (C_oo + NOISE_VAR * I)^-1``, and ``x_m = a * mean_m + t + C_mo K (x_o - a * mean_o - t)``. The
        operators depend only on which joints are missing, so they are kept per pattern (a joint stays
        missing for many frames).
        """
        gls, fill, base = self._operators(m)
        x_o = xy.reshape(-1)[np.repeat(~m, 2)]
        theta = gls @ x_o  # (a, t_x, t_y)
        return (base @ theta + fill @ x_o).reshape(-1, 2)

    def _operators(self, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(gls (3, n_o), fill (n_m, n_o), base (n_m, 3))`` of missing pattern ``m``: ``theta = gls @ x_o``,
        ``x_m = base @ theta + fill @ x_o`` (``fill`` already subtracts the observed part of ``G theta``)."""
        key = m.tobytes()
        ops = self._cache.get(key)
        if ops is not None:
            return ops
        oi, mi = np.flatnonzero(np.repeat(~m, 2)), np.flatnonzero(np.repeat(m, 2))

        def design(idx: np.ndarray) -> np.ndarray:  # columns: a (the mean pose), t_x, t_y
            g = np.zeros((len(idx), 3))
            g[:, 0] = self.mean[idx]
            g[:, 1] = idx % 2 == 0  # joint-major x, y: even coordinates are x
            g[:, 2] = idx % 2 == 1
            return g

        g_o, g_m = design(oi), design(mi)
        k = np.linalg.inv(self.cov[np.ix_(oi, oi)] + NOISE_VAR * np.eye(len(oi)))
        gls = np.linalg.solve(g_o.T @ k @ g_o, g_o.T @ k)
        ck = self.cov[np.ix_(mi, oi)] @ k
        fill = ck @ (np.eye(len(oi)) - g_o @ gls)
        ops = (gls, fill, g_m)
        if len(self._cache) >= 256:  # 2^17 patterns exist; a stream uses a few
            self._cache.clear()
        self._cache[key] = ops
        return ops


def normalise_poses(xy: np.ndarray) -> np.ndarray:
    """``(N, 17, 2)`` -> ``(N, 34)``: each pose centred on its joint centroid, divided by its RMS radius."""
    c = xy - xy.mean(axis=1, keepdims=True)
    r = np.sqrt((c**2).sum(axis=(1, 2)) / xy.shape[1])
    return (c / np.maximum(r, 1e-9)[:, None, None]).reshape(len(xy), -1)


def fit_pose_prior(poses_2d: np.ndarray, ridge: float = 1e-4) -> PosePrior:
    """Fit the prior on ``poses_2d (N, 17, 2|3)`` normalised screen coordinates of complete poses.

    Frames with a missing or non-finite joint are left out. ``ridge`` is added to the covariance's diagonal
    (the 34 coordinates have 3 exact dependencies after the normalisation, centroid x, y and radius, so the
    covariance alone is singular).
    """
    p = np.asarray(poses_2d, dtype=np.float64)
    if p.ndim != 3 or p.shape[1] != 17 or p.shape[2] not in (2, 3):
        raise ValueError(f"poses_2d must be (N, 17, 2|3), got {p.shape}")
    ok = np.isfinite(p).all(axis=(1, 2))
    if p.shape[2] == 3:
        ok &= (p[..., 2] > 0).all(axis=1)
    xy = p[ok, :, :2]
    if len(xy) < 35:
        raise ValueError(f"a pose prior needs at least 35 complete poses, got {len(xy)}")
    y = normalise_poses(xy)
    return PosePrior(y.mean(axis=0), np.cov(y.T) + ridge * np.eye(34), len(xy))


def load_pose_prior(name_or_path: str | Path) -> PosePrior | None:
    """The prior ``<models dir>/<name>.npz`` or at a path; None for ``"none"`` (missing joints are masked).

    Raises:
        PosePriorError: no such file, or not a prior.
    """
    from hdt_service.perception.lifter.registry import models_dir

    if str(name_or_path).lower() == "none":
        return None
    p = Path(name_or_path)
    if p.suffix != ".npz" and p.parent == Path("."):
        p = models_dir() / f"{name_or_path}.npz"
    if not p.is_file():
        raise PosePriorError(f"pose prior {str(name_or_path)!r}: no file {p} (fit one with `hdt train pose-prior`, "
                             "or 'none' to mask missing joints)")
    return PosePrior.load(p)


def lifter_input(frames: np.ndarray, missing: np.ndarray, prior: PosePrior | None,
                 derived: tuple[int, ...] = ()) -> np.ndarray:
    """What a lifter is shown for ``frames (..., 17, 3)`` (normalised screen x, y, confidence) with the
    ``missing (..., 17)`` joints: masked (:func:`~hdt_service.perception.lifter.masking.mask_missing`), then,
    with a ``prior``, those joints at its conditional mean (:meth:`PosePrior.impute`).

    ``derived``: joints the source's layout has no point for, built by the conversion from others
    (OpenPose's and COCO's spine, a midpoint); with a ``prior`` they are shown at its estimate too (on the
    validation subjects, P1 +5.8 % with the midpoint spine against Human3.6M's own, +2.4 % with the prior's;
    a one-off run, offline lifting). Without a prior they are shown as built.
    """
    from hdt_service.perception.lifter.masking import mask_missing

    masked = mask_missing(frames, missing)
    if prior is None:
        return masked
    shown = np.array(missing, dtype=bool, copy=True)
    shown[..., list(derived)] = True
    return prior.impute(masked, shown)
