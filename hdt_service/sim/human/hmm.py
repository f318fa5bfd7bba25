"""The hidden Markov model of worker hand motion (hmmlearn), fitted on clips.

Features are the two wrists relative to the pelvis in the body frame
(:func:`body_frame_wrists`), so a model fits clips in any placement;
:class:`~hdt_service.sim.human.models.HMMHuman` generates motion from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hdt_service.data.npz import NpzError, open_npz
from hdt_service.sim.human.body import J
from hdt_service.sim.human.errors import HumanModelError
from hdt_service.sim.human.placement import FPS_CLIP, heading


def body_frame_wrists(clip: np.ndarray) -> np.ndarray:
    """Wrist positions relative to the pelvis in each frame's body frame (x front, y left, z up).

    ``clip (T, 17, 3)`` world metres -> ``(T, 6)``: left wrist xyz, right wrist xyz.
    """
    h = heading(clip)
    c, s = h[:, 0], h[:, 1]
    out = []
    for w in (J["l_wrist"], J["r_wrist"]):
        d = clip[:, w] - clip[:, J["pelvis"]]
        out.append(np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1))
    return np.concatenate(out, axis=1)


@dataclass
class WorkerHMM:
    """A Gaussian HMM of worker hand positions (body frame, see :func:`body_frame_wrists`).

    Attributes:
        means: ``(K, 6)`` metres, mean wrist positions of each hidden state.
        covars: ``(K, 6)`` diagonal variances, m^2.
        transmat: ``(K, K)`` per-frame transition probabilities at ``fps``.
        startprob: ``(K,)``.
        fps: frame rate of the training clips, Hz.
    """

    means: np.ndarray
    covars: np.ndarray
    transmat: np.ndarray
    startprob: np.ndarray
    fps: float = FPS_CLIP
    meta: dict = field(default_factory=dict)

    @classmethod
    def fit(cls, clips: list[np.ndarray], n_states: int = 8, fps: float = FPS_CLIP, n_iter: int = 50,
            seed: int = 0) -> WorkerHMM:
        """Fit on world clips ``(T, 17, 3)`` (any placement: features are body-relative)."""
        from hmmlearn.hmm import GaussianHMM

        rng = np.random.default_rng(seed)
        # 1 mm jitter: held poses repeat exactly, and exact repeats collapse HMM states to zero variance
        feats = [body_frame_wrists(np.asarray(c, dtype=np.float64)) for c in clips]
        feats = [f + rng.normal(0, 1e-3, f.shape) for f in feats]
        X = np.concatenate(feats)
        if len(X) < n_states * 5:
            raise HumanModelError(f"{len(X)} frames are too few to fit {n_states} HMM states")
        # Dirichlet priors > 1 keep every transition row and the start distribution non-degenerate
        hmm = GaussianHMM(n_components=n_states, covariance_type="diag", n_iter=n_iter, random_state=seed,
                          min_covar=1e-4, transmat_prior=2.0, startprob_prior=2.0)
        lengths = [len(f) for f in feats]
        hmm.fit(X, lengths=lengths)
        # states EM left (nearly) empty keep their initial, meaningless parameters: drop them
        occupancy = hmm.predict_proba(X, lengths=lengths).sum(axis=0)
        keep = occupancy > max(0.01 * len(X), 2.0)
        if keep.sum() < 2:
            raise HumanModelError(f"HMM fit left {int(keep.sum())} populated state(s); give more varied clips")
        cov = np.asarray(hmm.covars_)  # hmmlearn expands "diag" to full (K, 6, 6) matrices
        cov = np.array([np.diag(c) for c in cov]) if cov.ndim == 3 else cov
        A = np.asarray(hmm.transmat_)[np.ix_(keep, keep)]
        start = np.asarray(hmm.startprob_)[keep] + 1e-6
        return cls(np.asarray(hmm.means_)[keep], cov[keep], A / A.sum(axis=1, keepdims=True), start / start.sum(),
                   fps, {"frames": len(X), "clips": len(clips), "states_fitted": n_states,
                         "states_kept": int(keep.sum()), "log_likelihood": float(hmm.score(X, lengths=lengths))})

    @property
    def n_states(self) -> int:
        return len(self.means)

    def log_likelihood_per_frame(self, clips: list[np.ndarray]) -> float:
        """Mean log-likelihood per frame of world clips ``(T, 17, 3)`` under this model (higher = better fit)."""
        from hmmlearn.hmm import GaussianHMM

        hmm = GaussianHMM(n_components=self.n_states, covariance_type="diag")
        hmm.n_features = self.means.shape[1]
        hmm.startprob_, hmm.transmat_ = self.startprob, self.transmat
        hmm.means_, hmm.covars_ = self.means, self.covars
        feats = [body_frame_wrists(np.asarray(c, dtype=np.float64)) for c in clips]
        X = np.concatenate(feats)
        return float(hmm.score(X, lengths=[len(f) for f in feats])) / len(X)

    def save(self, path: str | Path) -> None:
        """Write an npz with the model's arrays."""
        np.savez(path, means=self.means, covars=self.covars, transmat=self.transmat, startprob=self.startprob,
                 fps=self.fps)

    @classmethod
    def load(cls, path: str | Path) -> WorkerHMM:
        """Read a model written by :meth:`save` (no pickles run); errors name the file and the missing key."""
        try:
            with open_npz(path) as z:
                return cls(z["means"], z["covars"], z["transmat"], z["startprob"], float(z["fps"]))
        except NpzError as e:
            raise HumanModelError(f"not a worker HMM file: {e}") from None
        except KeyError as e:
            raise HumanModelError(f"{path}: not a worker HMM file ({e.args[0]})") from None
        except (OSError, ValueError) as e:
            raise HumanModelError(f"{path}: not a worker HMM file ({e})") from None

    def jump_chain(self) -> np.ndarray:
        """Transitions between *different* states (self-loops removed, rows normalised), ``(K, K)``."""
        A = self.transmat.copy()
        np.fill_diagonal(A, 0.0)
        rows = A.sum(axis=1, keepdims=True)
        K = self.n_states
        return np.where(rows > 1e-12, A / np.maximum(rows, 1e-12), (1 - np.eye(K)) / max(K - 1, 1))

    def mean_dwell_s(self) -> np.ndarray:
        """Expected time spent in each state per visit, seconds (geometric, 1 / (1 - a_ii) frames)."""
        return 1.0 / np.maximum(1.0 - np.diag(self.transmat), 1e-3) / self.fps

