"""Domain-adaptive density clustering (DADC), the paper's equations 1-11, batched in torch.

Pure computation on a batch of frame features ``(B, F, D)``; no model code here.
The symbols follow DESIGN.md (AC-HPE paper):

1. ``S_ij = ||x_i - x_j||^2``; we use ``d_ij = S_ij`` as the distance.
2. ``kNN(i)``: the ``K`` nearest other frames; ``KDist_i`` their distances.
3. KNN density ``KDen_i = K / sum_{j in kNN(i)} d_ij``.
4. Domain density ``rho_i = KDen_i + sum_{j in kNN(i)} KDen_j / d_ij``.
5-6. ``delta_i``: for the densest frame ``max_j d_ij``, else the distance to the
   nearest denser frame. Ties in density are broken by frame index (earlier =
   denser) so that a constant sequence has a well-defined order.
7. ``gamma_i = rho_i * delta_i`` (the paper writes it as ``rho_i <- rho_i delta_i``).
8. Critical point ``C_p = (gamma_max / 2, delta_max / 4)``.
9. Centres: ``gamma_i > C_p.x`` and ``delta_i > C_p.y``.
10. Outliers: below the critical density and above the line from the origin
    through the critical point, ``rho_i < R_x`` and ``delta_i > C_p.y * rho_i / R_x``
    with ``R_x = rho_max / 2`` (see the note below), and not a centre.
11. Every other frame joins the nearest centre.

Three choices the equations leave open, made here and documented:

* Eq 10 is evaluated on the density rho of eq 4, not on the product gamma of
  eq 7. Read with gamma it flags every non-centre: the densest frame has both
  the largest rho and (by eq 6) the largest delta, so ``gamma_max = rho_max *
  delta_max`` and ``delta_i > C_p.y * gamma_i / C_p.x`` reduces to
  ``rho_i < 2 rho_max``, true for every frame. On rho it is the usual
  decision-graph rule: sparse frames far from anything denser are outliers.

* A clip with no frame passing eq 9 (a constant sequence has ``delta = 0``
  everywhere) gets one centre: its densest frame. Every cluster needs a centre.
* The computation runs in float64 with ``d_ij + eps`` in the denominators
  (``eps = 1e-9 * mean(d) + 1e-30``), so identical frames give huge but finite
  densities instead of NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class DADCResult:
    """DADC of a batch of ``B`` clips of ``F`` frames (all tensors on the input's device).

    Attributes:
        density: ``(B, F)`` domain density rho (eq 4).
        delta: ``(B, F)`` delta distance (eq 6).
        gamma: ``(B, F)`` rho * delta (eq 7), the centre score.
        centres: ``(B, F)`` bool, eq 9 (at least one per clip).
        outliers: ``(B, F)`` bool, eq 10 (never a centre).
        assignment: ``(B, F)`` long, index of the frame's centre (eq 11); -1 for outliers.
    """

    density: torch.Tensor
    delta: torch.Tensor
    gamma: torch.Tensor
    centres: torch.Tensor
    outliers: torch.Tensor
    assignment: torch.Tensor

    @property
    def num_centres(self) -> torch.Tensor:
        """``(B,)`` number of centres per clip."""
        return self.centres.sum(dim=1)


def dadc(features: torch.Tensor, k: int = 5) -> DADCResult:
    """Cluster the frames of each clip (eqs 1-11).

    Args:
        features: ``(B, F, D)`` one feature vector per frame (any units).
        k: neighbours in the KNN density; clipped to ``F - 1``.

    Returns:
        A :class:`DADCResult`.
    """
    if features.ndim != 3:
        raise ValueError(f"dadc expects (B, F, D) features, got shape {tuple(features.shape)}")
    B, F, _ = features.shape
    if F < 2:
        raise ValueError(f"dadc needs at least 2 frames, got {F}")
    k = max(1, min(int(k), F - 1))
    x = features.detach().to(torch.float64)
    d = torch.cdist(x, x).pow(2)  # eq 1: (B, F, F) squared distances
    eps = 1e-9 * d.mean(dim=(1, 2), keepdim=True) + 1e-30
    eye = torch.eye(F, dtype=torch.bool, device=x.device)
    # eq 2: the K nearest other frames (self excluded by an infinite diagonal).
    knn_d, knn_i = torch.topk(d.masked_fill(eye, float("inf")), k, dim=2, largest=False)
    kden = k / (knn_d.sum(dim=2) + k * eps[..., 0])  # eq 3
    kden_nb = torch.gather(kden[:, None, :].expand(B, F, F), 2, knn_i)
    rho = kden + (kden_nb / (knn_d + eps)).sum(dim=2)  # eq 4

    # eq 5-6: j is denser than i if rho_j > rho_i, ties broken by index.
    idx = torch.arange(F, device=x.device)
    denser = (rho[:, None, :] > rho[:, :, None]) | (
        (rho[:, None, :] == rho[:, :, None]) & (idx[None, None, :] < idx[None, :, None])
    )
    has_denser = denser.any(dim=2)
    delta_nb = d.masked_fill(~denser, float("inf")).min(dim=2).values
    delta = torch.where(has_denser, delta_nb, d.max(dim=2).values)

    gamma = rho * delta  # eq 7
    cx = gamma.max(dim=1, keepdim=True).values / 2  # eq 8
    cy = delta.max(dim=1, keepdim=True).values / 4
    centres = (gamma > cx) & (delta > cy)  # eq 9
    densest = torch.nn.functional.one_hot(rho.argmax(dim=1), F).bool()
    centres = torch.where(centres.any(dim=1, keepdim=True), centres, densest)
    rx = rho.max(dim=1, keepdim=True).values / 2
    outliers = (rho < rx) & (delta > cy * rho / rx) & ~centres  # eq 10, on rho (module docstring)

    # eq 11: nearest centre; centres map to themselves, outliers to -1.
    nearest = d.masked_fill(~centres[:, None, :], float("inf")).argmin(dim=2)
    assignment = torch.where(centres, idx[None, :].expand(B, F), nearest)
    assignment = torch.where(outliers, torch.full_like(assignment, -1), assignment)
    return DADCResult(rho, delta, gamma, centres, outliers, assignment)


def rank_for_budget(result: DADCResult) -> torch.Tensor:
    """``(B, F)`` priority for keeping frames under a fixed budget (higher = keep first).

    Centres first (by gamma), then ordinary frames by gamma (the density rank
    that fills a budget larger than the number of centres), outliers last.
    """
    g = result.gamma
    # gamma >= 0, so an offset by tier keeps the tiers apart whatever the scale.
    scale = g.max(dim=1, keepdim=True).values + 1.0
    tier = result.centres.to(g.dtype) * 2 - result.outliers.to(g.dtype)
    return g / scale + tier
