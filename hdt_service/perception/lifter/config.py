"""Training configuration of ``hdt train lifter --config FILE`` (TOML or JSON).

Every field is documented here; the resolved config is saved next to the
weights (``config.json``) and quoted in the model card.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from hdt_service.perception.lifter.data import Augment, VirtualCameras
from hdt_service.perception.lifter.kinds import kind_of, kinds_with


class DataSourceCfg(BaseModel):
    """A Human3.6M-format folder and which of its subjects to train and evaluate on."""

    model_config = ConfigDict(extra="forbid")
    dir: str = Field(description="folder with data_3d_h36m.npz, data_2d_h36m_gt.npz, optional cameras.json")
    train_subjects: list[str] = Field(default_factory=list, description="subjects to train on")
    test_subjects: list[str] = Field(default_factory=list, description="held-out subjects evaluated at the end")
    val_subjects: list[str] = Field(default_factory=list, description="held-out subjects that choose: the "
                                    "learning curve's validation and the ship decision (never reported as a test)")
    label: str = Field("", description="name of this source in reports (default: the folder name)")
    weight: float | None = Field(None, gt=0, description="share of the training windows drawn from this source, "
                                 "relative to the other sources' weights (a source without one: 1); no source "
                                 "with a weight = every training window equally likely")


class PruneCfg(BaseModel):
    """One pruning setting (see ``PruneSpec``)."""

    model_config = ConfigDict(extra="forbid")
    pruner: Literal["dadc", "uniform", "motion", "attention", "kmeans"] = "dadc"
    prune_after: int = Field(1, ge=1, description="block index n after which frames are pruned")
    keep: int | None = Field(None, ge=1, description="frames kept (overrides keep_ratio)")
    keep_ratio: float | None = Field(0.25, gt=0, le=1, description="fraction of F kept")
    k: int = Field(5, ge=1, description="KNN neighbours of DADC's density")


class PruneTrainingCfg(BaseModel):
    """How a DSTformer is trained so one set of weights serves pruned and unpruned inference.

    Each step draws: no pruning with ``p_unpruned``; else the ``main`` setting with
    ``p_main`` (of the pruned steps); else a random pruner from ``others`` after a
    random block from ``other_blocks``, at the main budget.
    """

    model_config = ConfigDict(extra="forbid")
    p_unpruned: float = Field(0.3, ge=0, le=1)
    p_main: float = Field(0.5, ge=0, le=1)
    main: PruneCfg = Field(default_factory=PruneCfg)
    others: list[str] = Field(default_factory=lambda: ["dadc", "uniform", "motion", "attention", "kmeans"])
    other_blocks: list[int] = Field(default_factory=lambda: [1, 2, 3, 4])


class ShipCfg(BaseModel):
    """A model written to ``models/`` after training: the trained weights under ``name`` with ``prune``."""

    model_config = ConfigDict(extra="forbid")
    name: str
    prune: PruneCfg | None = None
    description: str = ""


class VirtualCamerasCfg(BaseModel):
    """See :class:`hdt_service.perception.lifter.data.VirtualCameras` (the defaults are its defaults)."""

    model_config = ConfigDict(extra="forbid")
    distance_m: tuple[float, float] = (2.0, 6.0)
    elevation_deg: tuple[float, float] = (-10.0, 50.0)
    roll_deg: float = 5.0
    aim_jitter_m: float = 0.25
    fov_deg: tuple[float, float] = (40.0, 90.0)
    resolutions: list[tuple[int, int]] = Field(
        default_factory=lambda: [(1000, 1000), (1280, 960), (1920, 1080), (1280, 720), (640, 480)])
    center_jitter: float = 0.04
    k1: tuple[float, float] = (-0.3, 0.05)
    k2: tuple[float, float] = (-0.05, 0.3)
    tangential: float = 0.002


class AugmentCfg(BaseModel):
    """See :class:`hdt_service.perception.lifter.data.Augment` (the defaults are the old, rig-only training)."""

    model_config = ConfigDict(extra="forbid")
    flip_prob: float = 0.5
    noise_prob: float = 0.8
    noise_std_max: float = 0.012
    drop_prob: float = 0.03
    drop_clip_prob: float = Field(0.0, ge=0, le=1)
    drop_max: float = Field(0.3, ge=0, le=1)
    swap_prob: float = Field(0.0, ge=0, le=1)
    p_virtual: float = Field(0.0, ge=0, le=1)
    bone_std: float = Field(0.0, ge=0, le=0.3)
    body_scale: tuple[float, float] = (1.0, 1.0)
    cameras: VirtualCamerasCfg = Field(default_factory=VirtualCamerasCfg)

    def build(self) -> Augment:
        """The :class:`~hdt_service.perception.lifter.data.Augment` these settings describe."""
        d = self.model_dump()
        cams = d.pop("cameras")
        cams["resolutions"] = tuple(tuple(r) for r in cams["resolutions"])
        return Augment(**d, cameras=VirtualCameras(**cams))


class LossCfg(BaseModel):
    """MotionBERT's loss: MPJPE + ``w_nmpjpe`` N-MPJPE + ``w_velocity`` velocity error (metres).

    MotionBERT weights the velocity term 20. With our noisy / dropped-joint 2D
    augmentation that term's gradient at initialisation was 12x the MPJPE
    gradient (measured: norm 9.5 vs 0.8) and drove the DSTformer to a static
    output it never left in a short CPU run; 2 keeps it comparable.
    """

    model_config = ConfigDict(extra="forbid")
    w_nmpjpe: float = 0.5
    w_velocity: float = 2.0


class TrainConfig(BaseModel):
    """Everything ``hdt train lifter`` needs.

    ``kind`` picks the network; ``model`` holds its size fields (DSTConfig,
    TCNConfig or MLPConfig). Training stops at ``steps`` or after
    ``max_minutes`` of wall time, whichever comes first; a rerun with the same
    ``out_dir`` resumes from ``out_dir/checkpoint.pt``.
    """

    model_config = ConfigDict(extra="forbid")
    kind: str = Field("dstformer", description="network kind, a name in lifter.kinds.KINDS (dstformer, tcn, mlp)")
    model: dict[str, Any] = Field(default_factory=dict, description="network size fields")
    data: list[DataSourceCfg]
    out_dir: str = Field("runs/lifter", description="checkpoints, curves, metrics")
    models_dir: str = Field("models", description="where shipped models and cards go")
    ship: list[ShipCfg] = Field(default_factory=list)
    prune_training: PruneTrainingCfg | None = None
    p_causal: float = Field(
        0.0, ge=0, le=1,
        description="dstformer: fraction of steps with causal temporal attention (unpruned), so the same "
                    "weights also serve cached causal streaming",
    )
    init_from: str = Field(
        "", description="a lifter checkpoint (a shipped name such as ``ac-hpe-full`` or a .pt path) whose weights "
                        "start a fresh run (a fine-tune); its kind and network size must match this config",
    )
    augment: AugmentCfg = Field(default_factory=AugmentCfg)
    loss: LossCfg = Field(default_factory=LossCfg)
    out_frames: int = Field(27, ge=1, description="frames regressed per training window (tcn, mlp)")
    stride: int = Field(9, ge=1, description="frames between training window starts")
    batch_size: int = Field(16, ge=1)
    steps: int = Field(2000, ge=1)
    max_minutes: float = Field(60.0, gt=0)
    lr: float = 1e-3
    weight_decay: float = 0.01
    seed: int = 0
    threads: int = Field(1, ge=1, description="torch CPU threads")
    eval_every: int = Field(100, ge=1, description="steps between validation points on the curve")
    val_windows: int = Field(64, ge=1, description="held-out windows per validation point")
    command: str = Field("", description="the command line, filled in by the CLI for the model card")

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, kind: str) -> str:
        kind_of(kind)  # KindError (a ValueError) names the known kinds
        return kind

    @model_validator(mode="after")
    def _causal_needs_cached_stream(self) -> TrainConfig:
        if self.p_causal > 0 and not kind_of(self.kind).supports_cached_stream:
            raise ValueError(f"p_causal is for a {kinds_with('supports_cached_stream')} (causal temporal "
                             f"attention), not a {self.kind}")
        return self


class ConfigError(ValueError):
    """The training config file is missing or invalid; the message names the file and the field."""


def load_config(path: str | Path) -> TrainConfig:
    """Read a TOML (``.toml``) or JSON config file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    try:
        raw = tomllib.loads(path.read_text()) if path.suffix == ".toml" else json.loads(path.read_text())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: cannot parse ({e})") from None
    try:
        return TrainConfig.model_validate(raw)
    except ValidationError as e:
        raise ConfigError(f"{path}: invalid training config:\n{e}") from None
