"""OVE6D-style 6D pose of one object from a depth image: retrieve, rotate in-plane, place, verify, refine.

Given a depth image (metres, 0 = missing), the camera and the object's pixels (a mask, or the
regions :func:`.segment.object_regions` finds), :meth:`Estimator.estimate`:

1. crops and normalises the object pixels (:mod:`.crops`) and encodes the crop;
2. retrieves the ``top_k`` codebook viewpoints with the most similar descriptors;
3. finds for each the in-plane rotation by polar FFT correlation against its template;
4. places the model: the template's offset from the crop point to the model centre, rotated into
   the query, taken from the query's crop point (the centroid ray at the median depth); the view is
   turned onto that ray (a template is seen on the optical axis, the query anywhere in the image);
5. verifies every candidate by rendering it (:mod:`.render`) and comparing with the observed depth
   (:func:`depth_agreement`: pixels within ``tol`` count for it, pixels the render puts where the
   camera saw farther, or object pixels it does not explain, against; pixels seen in front of the
   render are occlusions and do not count);
6. refines the best candidates with point-to-plane ICP (:mod:`.icp`) and keeps the best verified pose,
   refined or not (an ICP that slid into another basin lowers the agreement and is dropped);
7. when that pose verifies below ``ppf_below`` (an occluder hid part of the object: the visible
   silhouette's descriptor and centroid no longer match the right template, which then ranks far
   outside the top-k), adds point-pair-feature hypotheses (:mod:`.ppf`: local votes that the hidden
   part does not change), each moved by a few ICP steps, verified, the best refined, and keeps the
   best verified pose of all.

:meth:`Estimator.track` refines from the last pose instead (ICP on the pixels around its rendered
silhouette); the tracker falls back to :meth:`estimate` when the agreement drops (the object is lost).

Poses map model to camera (``x_cam = R x_model + t``, metres; camera x right, y down, z forward).
``score`` (0..1) is the verified agreement: the confidence.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from hdt_service.perception.objects.codebook import Codebook
from hdt_service.perception.objects.crops import CropError, make_crop, polar, polar_spectrum
from hdt_service.perception.objects.encoder import Encoder
from hdt_service.perception.objects.geometry import backproject, rot_z, rotation_between
from hdt_service.perception.objects.icp import icp_point_to_plane, icp_projective
from hdt_service.perception.objects.model import ObjectModel
from hdt_service.perception.objects.ppf import PpfModel, ppf_hypotheses, scene_points
from hdt_service.perception.objects.render import Intrinsics, render_depth
from hdt_service.perception.objects.segment import object_regions


class EstimationError(ValueError):
    """No pose can be estimated from this input (no object pixels, a depth / mask of the wrong shape)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """Knobs of :class:`Estimator`.

    Attributes:
        top_k: codebook viewpoints retrieved and verified.
        inplane_top: in-plane angles tried per viewpoint.
        refine_top: verified candidates refined by ICP.
        icp: refine with ICP at all (off: the retrieval-only pose, for comparison).
        icp_kind: ``projective`` (pairs by projecting the model into the image; fast) or ``tree``
            (nearest model point of each observed point; wider basin, slower).
        icp_iterations: ICP iterations of a full estimate; tracking_iterations: of a tracking update.
        tol_fraction, tol_min_m: depth agreement tolerance = max(tol_min_m, tol_fraction x diameter).
        max_points: observed points used by ICP (a fixed subsample).
        lost_score: a tracking update scoring below this counts as lost (full estimation next).
        ppf: add point-pair-feature hypotheses (:mod:`.ppf`) when the best retrieved, refined pose
            verifies below ``ppf_below`` (partial occlusion: retrieval's whole-silhouette descriptor fails).
        ppf_ref_step: every this many thinned scene points is a voting reference; ppf_keep: pose
            clusters verified; ppf_cap: the model table's buckets are thinned to this many pairs (the
            features of flat faces fill huge buckets that cost time and say little); ppf_pre_iterations:
            ICP steps on every point-pair hypothesis before they are ranked (with ``icp``).
    """

    top_k: int = 8
    inplane_top: int = 2
    refine_top: int = 2
    icp: bool = True
    icp_kind: str = "projective"
    icp_iterations: int = 15
    tracking_iterations: int = 8
    tol_fraction: float = 0.05
    tol_min_m: float = 0.006
    max_points: int = 600
    lost_score: float = 0.5
    ppf: bool = True
    ppf_below: float = 0.9
    ppf_ref_step: int = 5
    ppf_keep: int = 8
    ppf_cap: int = 100
    ppf_pre_iterations: int = 5


@dataclass(frozen=True)
class PoseEstimate:
    """A model-to-camera pose, its verified agreement (0..1) and how long it took (milliseconds)."""

    R: np.ndarray
    t: np.ndarray
    score: float
    ms: float

    def to_json(self) -> dict:
        """``{"R": 3x3, "t": [x, y, z], "score", "ms"}`` (the ``hdt objects estimate`` output)."""
        return {"R": [[float(v) for v in row] for row in self.R], "t": [float(v) for v in self.t],
                "score": float(self.score), "ms": float(self.ms)}


def depth_agreement(observed: np.ndarray, rendered: np.ndarray, mask: np.ndarray | None, tol: float) -> float:
    """Agreement of a rendered depth with the observed one over a window (0..1; see the module docstring).

    ``mask``: the object's observed pixels (their not being rendered counts against), or None (tracking:
    only the rendered pixels count).
    """
    rv, ov = rendered > 0, observed > 0
    both = rv & ov
    diff = observed - rendered
    close = both & (np.abs(diff) < tol)
    if mask is not None:
        inlier = close & mask
        occluded = both & ~mask & (diff < -tol)
        against = (both & ~inlier & ~occluded).sum() + (mask & ov & ~rv).sum()
    else:
        inlier = close
        against = (both & (diff > tol)).sum()
    n_in = int(inlier.sum())
    total = n_in + int(against)
    return n_in / total if total else 0.0


class Estimator:
    """Pose estimation and tracking of one object model with its codebook (see the module docstring).

    Args:
        model: the object; codebook: its templates (:func:`.codebook.get_codebook`) made with ``encoder``.
        symmetric: the object looks the same under some rotations: candidates are deduplicated by
            ADD-S (their visible shapes) rather than by rotation, so symmetric twins do not fill the top-k.
    """

    def __init__(self, model: ObjectModel, codebook: Codebook, encoder: Encoder,
                 config: EstimatorConfig | None = None, symmetric: bool = False) -> None:
        if codebook.encoder != encoder.name:
            raise ValueError(f"codebook made with encoder {codebook.encoder!r}, given {encoder.name!r}")
        self.model, self.codebook, self.encoder = model, codebook, encoder
        self.cfg = config or EstimatorConfig()
        self.symmetric = symmetric
        self.tol = max(self.cfg.tol_min_m, self.cfg.tol_fraction * model.diameter)
        self._rng = np.random.default_rng(0)
        corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=np.float64)
        lo, hi = model.vertices.min(0), model.vertices.max(0)
        self._corners = lo + corners * (hi - lo)
        self._sym_points = model.samples[:: max(1, len(model.samples) // 32)]
        self._ppf = (PpfModel.build(model.samples, model.normals, model.diameter, cap=self.cfg.ppf_cap)
                     if self.cfg.ppf else None)

    # -- full estimation --------------------------------------------------------
    def estimate(self, depth: np.ndarray, K: Intrinsics, mask: np.ndarray | None = None) -> PoseEstimate:
        """The pose from ``depth`` ``(H, W)`` metres, camera ``K`` and optional object ``mask`` ``(H, W)`` bool."""
        t0 = time.perf_counter()
        depth = self._check(depth, K, mask)
        if mask is not None:
            regions = [np.asarray(mask, dtype=bool)]
        else:
            regions = object_regions(depth, K.fx, K.fy, K.cx, K.cy, self.model.diameter, self._rng)
            if not regions:
                raise EstimationError("no region of the depth image looks like the object (no mask given: the "
                                      "plane removal and clustering found nothing of its size)")
        best = None
        for region in regions:
            est = self._estimate_region(depth, K, region)
            if est is not None and (best is None or est[2] > best[2]):
                best = est
        if best is None:
            raise EstimationError("too few object pixels with depth in the mask")
        R, t, score = best
        return PoseEstimate(R, t, score, (time.perf_counter() - t0) * 1e3)

    def _estimate_region(self, depth: np.ndarray, K: Intrinsics, mask: np.ndarray):
        cfg, m = self.cfg, self.model
        rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        if len(rows) == 0:
            return None
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        try:  # the mask's bounding box holds every object pixel: work on it alone
            crop = make_crop(depth[r0:r1, c0:c1], mask[r0:r1, c0:c1], K.fx, K.fy, K.cx, K.cy, m.diameter,
                             u0=int(c0), v0=int(r0))
        except CropError:
            return None
        spec = polar_spectrum(polar(crop.image))
        desc = self.encoder.encode(crop.image[None], spec[None])[0]
        sims = self.codebook.descriptors @ desc
        k = min(cfg.top_k * (2 if self.symmetric else 1), len(sims))
        idx = np.argpartition(-sims, k - 1)[:k]
        idx = idx[np.argsort(-sims[idx])]
        angles, _ = inplane_angles_for(spec, self.codebook, idx, cfg.inplane_top)
        ray = crop.point / np.linalg.norm(crop.point)
        R_ray = rotation_between(np.array([0.0, 0.0, 1.0]), ray)
        cands = []
        for j, i in enumerate(idx):
            for a in angles[j]:
                turn = R_ray @ rot_z(a)
                R = turn @ self.codebook.rotations[i].astype(np.float64)
                centre = crop.point - turn @ self.codebook.offsets[i].astype(np.float64)
                cands.append((R, centre - R @ m.centre))
        cands = self._dedupe(cands, cfg.top_k * cfg.inplane_top)
        window = self._window((r0, r1, c0, c1), K)
        scored = []
        for R, t in cands:
            t, score = self._verify(depth, mask, K, R, t, window, correct_depth=True)
            scored.append((score, R, t))
        scored.sort(key=lambda s: -s[0])
        best = self._refine(scored, depth, mask, K, window)
        if cfg.ppf and self._ppf is not None and best[2] < cfg.ppf_below:
            # retrieval describes the whole silhouette, which an occluder changes; point pairs are local
            u0, v0, w, h = window
            pts, nrm = scene_points(depth[v0:v0 + h, u0:u0 + w], mask[v0:v0 + h, u0:u0 + w], K.fx, K.fy, K.cx,
                                    K.cy, m.diameter, u0, v0)
            hyps = ppf_hypotheses(self._ppf, pts, nrm, ref_step=cfg.ppf_ref_step, keep=cfg.ppf_keep)
            extra = []
            sub = np.where(mask[v0:v0 + h, u0:u0 + w], depth[v0:v0 + h, u0:u0 + w], 0.0)
            for R, t, _votes in hyps:
                if cfg.icp and cfg.ppf_pre_iterations > 0:
                    # a vote's pose is quantised (12 degree bins): a few ICP steps before it is ranked, so
                    # that the right one is not outranked by a wrong one that happens to sit closer
                    res = icp_projective(sub, K.fx, K.fy, K.cx, K.cy, m, R, t, cfg.ppf_pre_iterations,
                                         max_dist=0.1 * m.diameter, u0=u0, v0=v0)
                    R, t = res.R, res.t
                _, score = self._verify(depth, mask, K, R, t, window, correct_depth=False)
                extra.append((score, R, t))
            extra.sort(key=lambda s: -s[0])
            if extra:
                alt = self._refine(extra, depth, mask, K, window)
                if alt[2] > best[2]:
                    best = alt
        return best

    def _refine(self, scored: list, depth: np.ndarray, mask: np.ndarray, K: Intrinsics,
                window: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray, float]:
        """The best of the verified candidates ``scored`` ((score, R, t), best first), its top ones refined by ICP."""
        cfg, m = self.cfg, self.model
        if not cfg.icp:
            score, R, t = scored[0]
            return R, t, score
        u0, v0, w, h = window
        if cfg.icp_kind == "tree":
            pts = self._points(depth, mask, K, window)
        else:  # the object's own pixels only: neighbours and the bench cannot pull the model
            sub = np.where(mask[v0:v0 + h, u0:u0 + w], depth[v0:v0 + h, u0:u0 + w], 0.0)
        best = None
        for score0, R, t in scored[: cfg.refine_top]:
            if best is None or score0 > best[2]:  # refinement is kept only where it raises the agreement
                best = (R, t, score0)
            if cfg.icp_kind == "tree":
                res = icp_point_to_plane(pts, m, R, t, cfg.icp_iterations)
            else:
                res = icp_projective(sub, K.fx, K.fy, K.cx, K.cy, m, R, t, cfg.icp_iterations,
                                     max_dist=max(0.008, 0.04 * m.diameter), u0=u0, v0=v0,
                                     start_dist=0.1 * m.diameter)
            _, score = self._verify(depth, mask, K, res.R, res.t, window, correct_depth=False)
            if score > best[2]:
                best = (res.R, res.t, score)
        return best

    def _dedupe(self, cands: list, keep: int) -> list:
        """Drop candidates that are the same pose as a better one (by rotation, or by ADD-S when symmetric)."""
        if not cands:
            return []
        Rs = np.stack([R for R, _ in cands])
        ts = np.stack([t for _, t in cands])
        if self.symmetric:  # each candidate's sparse points, to be looked up on the dense model surface
            pts = np.einsum("pj,nij->npi", self._sym_points, Rs) + ts[:, None, :]
            tree, limit = self.model.tree, 0.03 * self.model.diameter
        cos_limit = np.cos(np.radians(4.0))
        kept: list[int] = []
        for i in range(len(cands)):
            if kept:
                if self.symmetric:
                    # ADD-S of this candidate against each kept one: its points in the kept pose's model
                    # frame, to the nearest of the model's surface samples (a symmetric twin lies on them)
                    local = np.einsum("kpj,kji->kpi", pts[i][None] - ts[kept][:, None, :], Rs[kept])
                    dist = tree.query(local.reshape(-1, 3))[0].reshape(len(kept), -1)
                    same = bool((dist.mean(1) < limit).any())
                else:  # trace(R^T R2) of each kept R2: the cosine of the angle between them, x2 + 1
                    same = bool((((Rs[kept] * Rs[i]).sum((1, 2)) - 1) / 2 > cos_limit).any())
                if same:
                    continue
            kept.append(i)
            if len(kept) >= keep:
                break
        return [cands[i] for i in kept]

    # -- tracking -----------------------------------------------------------------
    def track(self, depth: np.ndarray, K: Intrinsics, R: np.ndarray, t: np.ndarray) -> PoseEstimate:
        """Refine the last pose ``(R, t)`` on a new frame: projective ICP in its window, verified by rendering."""
        t0 = time.perf_counter()
        self._check_shape(depth, K, None)
        window = self._project_window(R, t, K)
        if window is None:  # the last pose is out of the image
            return PoseEstimate(np.asarray(R), np.asarray(t), 0.0, (time.perf_counter() - t0) * 1e3)
        u0, v0, w, h = window
        obs = _sanitise(depth[v0:v0 + h, u0:u0 + w])
        res = icp_projective(obs, K.fx, K.fy, K.cx, K.cy, self.model, R, t, self.cfg.tracking_iterations,
                             u0=u0, v0=v0)
        s = max(1, round(max(w, h) / (VERIFY_PX * WINDOW_SPAN)))
        obs_s = obs[::s, ::s]
        Ks = Intrinsics(K.fx / s, K.fy / s, (K.cx - u0) / s, (K.cy - v0) / s, obs_s.shape[1], obs_s.shape[0])
        rend = render_depth(self.model.vertices, self.model.faces, res.R, res.t, Ks)
        score = depth_agreement(obs_s, rend, None, self.tol)
        return PoseEstimate(res.R, res.t, score, (time.perf_counter() - t0) * 1e3)

    def warm_up(self) -> float:
        """Run every compiled kernel once on a render of the model itself; the seconds it took.

        numba compiles the renderer, ICP and point-pair kernels on their first call (cached on disk
        after that); on a fresh install the service's first frame took 2.7 s and a later full estimate
        (the point-pair kernels) 14 s. A live service calls this before it declares itself up. The synthetic
        frame is the model 0.5 m in front of a 160 x 120 camera, a third of its pixels hidden; the
        point-pair path runs whatever that pose scores.
        """
        t0 = time.perf_counter()
        K = Intrinsics(150.0, 150.0, 79.5, 59.5, 160, 120)
        R = rot_z(0.4) @ rotation_between(np.array([0.0, 0.0, 1.0]), np.array([0.3, -0.4, 1.0]))
        t = np.array([0.0, 0.0, 0.5]) - R @ self.model.centre
        depth = render_depth(self.model.vertices, self.model.faces, R, t, K)
        mask = depth > 0
        mask[:, : int(np.percentile(np.flatnonzero(mask.any(0)), 33)) + 1] = False
        try:
            self.estimate(depth, K, mask)
            self.track(depth, K, R, t)
            if self._ppf is not None:
                pts, nrm = scene_points(depth, mask, K.fx, K.fy, K.cx, K.cy, self.model.diameter)
                ppf_hypotheses(self._ppf, pts, nrm, ref_step=self.cfg.ppf_ref_step, keep=self.cfg.ppf_keep)
        except EstimationError:  # a model too small to see at 0.5 m still compiled what it reached
            pass
        return time.perf_counter() - t0

    # -- helpers ------------------------------------------------------------------
    def _check(self, depth: np.ndarray, K: Intrinsics, mask: np.ndarray | None) -> np.ndarray:
        self._check_shape(depth, K, mask)
        return _sanitise(depth)

    def _check_shape(self, depth: np.ndarray, K: Intrinsics, mask: np.ndarray | None) -> None:
        d = np.asarray(depth)
        if d.shape != (K.height, K.width):
            raise EstimationError(f"depth image is {d.shape[::-1] if d.ndim == 2 else d.shape} (w, h), the "
                                  f"intrinsics say {K.width}x{K.height}")
        if mask is not None and np.asarray(mask).shape != d.shape:
            raise EstimationError(f"mask shape {np.asarray(mask).shape} != depth shape {d.shape}")

    def _window(self, bbox: tuple[int, int, int, int], K: Intrinsics) -> tuple[int, int, int, int]:
        """``(u0, v0, w, h)``: the mask's bounding box (rows r0:r1, cols c0:c1) grown by ``WINDOW_SPAN``."""
        r0, r1, c0, c1 = bbox
        grow = int(0.5 * (WINDOW_SPAN - 1.0) * max(r1 - r0, c1 - c0)) + 4
        u0, v0 = max(int(c0) - grow, 0), max(int(r0) - grow, 0)
        u1, v1 = min(int(c1) + grow, K.width), min(int(r1) + grow, K.height)
        return u0, v0, u1 - u0, v1 - v0

    def _project_window(self, R: np.ndarray, t: np.ndarray, K: Intrinsics) -> tuple[int, int, int, int] | None:
        c = self._corners @ np.asarray(R).T + np.asarray(t)
        if (c[:, 2] <= 0.01).any():
            return None
        u = K.fx * c[:, 0] / c[:, 2] + K.cx
        v = K.fy * c[:, 1] / c[:, 2] + K.cy
        grow = 0.15 * max(u.max() - u.min(), v.max() - v.min()) + 3
        u0, v0 = max(int(u.min() - grow), 0), max(int(v.min() - grow), 0)
        u1, v1 = min(int(u.max() + grow), K.width - 1), min(int(v.max() + grow), K.height - 1)
        if u1 <= u0 or v1 <= v0:
            return None
        return u0, v0, u1 - u0 + 1, v1 - v0 + 1

    def _points(self, depth: np.ndarray, mask: np.ndarray, K: Intrinsics,
                window: tuple[int, int, int, int]) -> np.ndarray:
        u0, v0, w, h = window
        pts = backproject(depth[v0:v0 + h, u0:u0 + w], mask[v0:v0 + h, u0:u0 + w], K.fx, K.fy, K.cx, K.cy, u0, v0)
        if len(pts) > self.cfg.max_points:
            pts = pts[self._rng.choice(len(pts), self.cfg.max_points, replace=False)]
        return pts

    def _verify(self, depth: np.ndarray, mask: np.ndarray, K: Intrinsics, R: np.ndarray, t: np.ndarray,
                window: tuple[int, int, int, int], correct_depth: bool) -> tuple[np.ndarray, float]:
        """Render ``(R, t)`` in ``window``; optionally shift it along its ray to the observed depth; agreement.

        The window is compared at a stride that leaves about ``VERIFY_PX`` pixels across the object
        (the agreement is a fraction: full resolution would only cost time).
        """
        u0, v0, w, h = window
        s = max(1, round(max(w, h) / (VERIFY_PX * WINDOW_SPAN)))
        obs, m = depth[v0:v0 + h:s, u0:u0 + w:s], mask[v0:v0 + h:s, u0:u0 + w:s]
        Ks = Intrinsics(K.fx / s, K.fy / s, (K.cx - u0) / s, (K.cy - v0) / s, obs.shape[1], obs.shape[0])
        rend = render_depth(self.model.vertices, self.model.faces, R, t, Ks)
        if correct_depth:
            both = (rend > 0) & (obs > 0) & m
            if both.sum() >= 10:
                dz = float(np.median(obs[both] - rend[both]))
                t = t + dz * t / t[2]
                rend = np.where(rend > 0, rend + dz, 0.0)
        return t, depth_agreement(obs, rend, m, self.tol)


VERIFY_PX = 48
"""Verification compares about this many pixels across the object."""
WINDOW_SPAN = 1.5
"""The verification window is the mask's bounding box grown to this many times its size."""


def _sanitise(depth: np.ndarray) -> np.ndarray:
    """float32 metres with every non-finite or negative value as 0 (missing)."""
    d = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    d[d < 0] = 0.0
    return d


def inplane_angles_for(spec: np.ndarray, codebook: Codebook, idx: np.ndarray, top: int):
    """In-plane angles of the query spectrum against the templates ``idx`` (see :func:`.crops.inplane_angles`)."""
    from hdt_service.perception.objects.crops import inplane_angles

    return inplane_angles(spec, codebook.spectra(idx), top=top)
