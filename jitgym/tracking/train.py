"""Training JitTrack (and the MOTR baseline: the same loop with the components off).

Recipe (the paper's, sized for a CPU): stage 1 pretrains the detector part on single frames
(:mod:`jitgym.tracking.pretrain`, loaded with ``init_detector``); stage 2 here: batch 1 clip,
clip length 2 → 3 → 4 → 5 at 40 %, 65 % and 85 % of the steps (the paper stops at 4; a fifth
frame gives track queries one more propagation to learn from), AdamW lr 2e-4 (weight decay
1e-4) dropped ×0.1 at 60 % of the steps, gradient clipping at 0.1, MOT augmentations (random
resize and crop, flips) from :class:`~jitgym.tracking.data.clips.MotClipDataset`. Checkpoints
every ``checkpoint_every`` steps (and at the end, and when ``max_minutes`` runs out) hold the
optimiser state, so ``--resume`` continues exactly where a run stopped. Scalars go to
TensorBoard under ``out_dir/tb`` when the ``tensorboard`` package is installed.

Seeding: the entry point seeds torch (model init) and a ``torch.Generator`` for the training
randomness (denoising noise, QIM); the clip sampler is seeded by ``seed`` and the epoch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from jitgym.tracking.data.clips import ClipSamplerConfig, MotClipDataset
from jitgym.tracking.data.motchallenge import read_motchallenge_split
from jitgym.tracking.model.checkpoint import (
    check_resume_settings,
    load_checkpoint,
    save_checkpoint,
)
from jitgym.tracking.model.clip_forward import forward_clip
from jitgym.tracking.model.config import (
    PRESETS,
    ModelConfig,
    TrackerConfig,
    model_config_from_dict,
    preset,
)
from jitgym.tracking.model.losses import ClipCriterion
from jitgym.tracking.model.model import JitTrackModel, check_backbone_precision


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run is built from (the YAML keys of ``--config``)."""

    preset: str = "jittrack"  # "jittrack" | "motr-baseline" | an ablation or drift row name
    data_root: str = "data/jit"
    train_split: str = "train"
    out_dir: str = "runs/track/jittrack"
    total_steps: int = 12_000
    clip_schedule: tuple[tuple[float, int], ...] = ((0.0, 2), (0.4, 3), (0.65, 4), (0.85, 5))
    lr: float = 2e-4
    weight_decay: float = 1e-4
    lr_drop_at: float = 0.6
    grad_clip: float = 0.1
    max_stride: int = 3  # frames between clip frames (10 fps data: up to 0.3 s)
    max_minutes: float | None = None
    checkpoint_every: int = 500
    log_every: int = 25
    seed: int = 0
    threads: int = 2
    device: str = "auto"
    init_detector: str | None = None
    """Stage-1 weights (``jitgym track pretrain``'s ``detector.pt``) for the backbone, encoder
    and heatmap head; None trains everything from scratch."""
    backbone_precision: str = "float32"
    """``"float32"`` or ``"bfloat16"`` (mixed precision in the CNN backbone only, see
    :data:`~jitgym.tracking.model.config.BACKBONE_PRECISIONS`); the checkpoint's weights are
    float32 either way and the run time runs them in float32."""
    model: dict | None = None
    """:class:`~jitgym.tracking.model.config.ModelConfig` fields that replace the preset's
    defaults, e.g. ``{"dec_layers": 2}``; None keeps them. With ``init_detector`` only the
    decoder-side fields (:data:`~jitgym.tracking.pretrain.DECODER_ONLY_FIELDS`) may differ
    from the detector's."""

    def __post_init__(self) -> None:
        if not (isinstance(self.total_steps, int) and self.total_steps >= 1):
            raise ValueError(f"total_steps must be an int >= 1, got {self.total_steps!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr!r}")
        if not 0 <= self.lr_drop_at <= 1:
            raise ValueError(f"lr_drop_at must be a fraction in [0, 1], got {self.lr_drop_at!r}")
        fr = [f for f, _ in self.clip_schedule]
        if not fr or fr[0] != 0.0 or fr != sorted(fr):
            raise ValueError(
                f"clip_schedule must start at 0.0 and increase, got {self.clip_schedule}"
            )
        check_backbone_precision(self.backbone_precision)
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device must be auto, cpu or cuda, got {self.device!r}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ValueError(f"max_minutes must be > 0, got {self.max_minutes!r}")
        self.model_config()  # a bad override fails here, naming the field

    def model_config(self) -> ModelConfig:
        """The network sizes: :class:`ModelConfig`'s defaults with ``model`` applied."""
        if self.model is None:
            return ModelConfig()
        if not isinstance(self.model, dict):
            raise ValueError(f"model must be a dict of ModelConfig fields, got {self.model!r}")
        return model_config_from_dict({**dataclasses.asdict(ModelConfig()), **self.model})

    def tracker_config(self) -> TrackerConfig:
        from jitgym.tracking.model.config import ablation_rows, denoising_rows, drift_rows

        model = self.model_config()
        rows = {**ablation_rows(model), **denoising_rows(model), **drift_rows(model)}
        if self.preset in rows:
            return rows[self.preset]
        if self.preset not in PRESETS:
            raise ValueError(
                f"unknown preset {self.preset!r}; choose one of {sorted(PRESETS)} or a row of "
                f"{sorted(rows)}"
            )
        return preset(self.preset, model)

    def clip_length_at(self, step: int) -> int:
        frac = step / self.total_steps
        return [n for f, n in self.clip_schedule if f <= frac][-1]

    @classmethod
    def from_file(cls, path: str | Path, **overrides) -> TrainConfig:
        """Read a YAML (or JSON) file of TrainConfig fields; ``overrides`` win."""
        import yaml

        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of TrainConfig fields")
        data.update({k: v for k, v in overrides.items() if v is not None})
        valid = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(data) - valid)
        if bad:
            raise ValueError(f"{path}: unknown TrainConfig fields {bad}; accepted: {sorted(valid)}")
        if "clip_schedule" in data:
            data["clip_schedule"] = tuple(tuple(x) for x in data["clip_schedule"])
        return cls(**data)


RESUMABLE_CHANGES = (
    "total_steps",
    "max_minutes",
    "threads",
    "device",
    "log_every",
    "checkpoint_every",
    "out_dir",
    "init_detector",
)
""":class:`TrainConfig` fields a resumed stage-2 run may change (``total_steps`` extends or
shortens the run, and ``init_detector`` is not read again: the weights come from ``last.pt``);
any other change is refused, since it would make the resumed run a different one. The tracker
config (preset and model sizes) is checked by :func:`load_checkpoint` itself."""


def _check_resume(path: Path, stored: dict | None, cfg: TrainConfig) -> None:
    """Refuse to resume the run in ``path`` (whose ``meta["train_config"]`` is ``stored``)
    with other settings than :data:`RESUMABLE_CHANGES`."""
    wanted = dataclasses.asdict(cfg)
    # Checkpoints written before the precision switch ran the backbone in float32; fields
    # older checkpoints do not record are not checked.
    stored = {**wanted, "backbone_precision": "float32", **(stored or {})}
    check_resume_settings(path, stored, wanted, RESUMABLE_CHANGES)


@dataclass
class TrainState:
    step: int = 0
    elapsed_s: float = 0.0
    losses: list[float] = field(default_factory=list)


def _device(cfg: TrainConfig) -> torch.device:
    if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True) -> Path:
    """Train per ``cfg``; returns the path of the final checkpoint (``out_dir/last.pt``)."""
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    device = _device(cfg)
    last = out / "last.pt"
    state = TrainState()
    tracker_cfg = cfg.tracker_config()
    if resume and last.exists():
        loaded = load_checkpoint(last, expected_config=tracker_cfg, map_location=device)
        _check_resume(last, loaded.meta.get("train_config"), cfg)
        model = loaded.model.to(device)
        extra = loaded.extra
        state = TrainState(step=int(extra["step"]), elapsed_s=float(extra["elapsed_s"]))
    else:
        torch.manual_seed(cfg.seed)
        model = JitTrackModel(tracker_cfg)
        if cfg.init_detector is not None:
            from jitgym.tracking.pretrain import load_detector

            load_detector(model, cfg.init_detector)
        model = model.to(device)
        extra = None
    model.train()
    model.backbone_autocast = check_backbone_precision(cfg.backbone_precision)
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    generator = torch.Generator().manual_seed(cfg.seed + 1)
    if extra is not None:
        optimizer.load_state_dict(extra["optimizer"])
        generator.set_state(extra["generator"])
    criterion = ClipCriterion(tracker_cfg)
    sequences = read_motchallenge_split(Path(cfg.data_root) / cfg.train_split)
    dataset = MotClipDataset(
        sequences,
        ClipSamplerConfig(
            clip_length=cfg.clip_length_at(state.step), max_stride=cfg.max_stride, seed=cfg.seed
        ),
    )
    writer = _tensorboard(out / "tb")
    (out / "train_config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2))

    def save(path: Path) -> None:
        save_checkpoint(
            path,
            model,
            meta={
                "train_config": dataclasses.asdict(cfg),
                "step": state.step,
                "elapsed_s": round(state.elapsed_s, 1),
                "device": str(device),
                "hardware": f"{platform.machine()} {torch.get_num_threads()} threads",
                "data": {
                    "root": cfg.data_root,
                    "split": cfg.train_split,
                    "sequences": len(sequences),
                },
            },
            extra={
                "optimizer": optimizer.state_dict(),
                "generator": generator.get_state(),
                "step": state.step,
                "elapsed_s": state.elapsed_s,
            },
        )

    t_start = time.perf_counter() - state.elapsed_s
    bar = tqdm(
        total=cfg.total_steps, initial=state.step, desc=f"train {cfg.preset}", disable=not progress
    )
    rng = np.random.default_rng([cfg.seed, state.step])
    running = None
    while state.step < cfg.total_steps:
        clip_len = cfg.clip_length_at(state.step)
        if clip_len != dataset.clip_length:
            dataset.set_clip_length(clip_len)
        dataset.set_epoch(state.step)
        lr = cfg.lr * (0.1 if state.step >= cfg.lr_drop_at * cfg.total_steps else 1.0)
        for g in optimizer.param_groups:
            g["lr"] = lr
        clip = dataset[int(rng.integers(len(dataset)))]
        losses = forward_clip(model, clip, criterion, generator)
        loss = losses["loss"]
        optimizer.zero_grad(set_to_none=True)
        if torch.isfinite(loss) and loss.requires_grad:
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
        state.step += 1
        state.elapsed_s = time.perf_counter() - t_start
        value = float(loss.detach())
        running = value if running is None else 0.98 * running + 0.02 * value
        bar.update()
        if state.step % cfg.log_every == 0:
            bar.set_postfix(loss=f"{running:.3f}", clip=clip_len, lr=f"{lr:.0e}")
            if writer is not None:
                for k, v in losses.items():
                    if k.startswith("loss") or k.startswith("num"):
                        writer.add_scalar(
                            f"train/{k}", float(torch.as_tensor(v).detach()), state.step
                        )
                writer.add_scalar("train/lr", lr, state.step)
                writer.add_scalar("train/clip_length", clip_len, state.step)
        if state.step % cfg.checkpoint_every == 0:
            save(last)
        if cfg.max_minutes is not None and state.elapsed_s > 60 * cfg.max_minutes:
            break
    bar.close()
    save(last)
    if writer is not None:
        writer.close()
    return last


def _tensorboard(path: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard not installed: train without scalars
        return None
    return SummaryWriter(str(path))


def steps_per_minute(cfg: TrainConfig, steps: int = 20) -> float:
    """Measure this machine's training speed (clip length 4) for sizing ``total_steps``."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    model = JitTrackModel(cfg.tracker_config()).train()
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr)
    seqs = read_motchallenge_split(Path(cfg.data_root) / cfg.train_split)[:3]
    ds = MotClipDataset(seqs, ClipSamplerConfig(clip_length=4, max_stride=cfg.max_stride))
    t0 = time.perf_counter()
    for k in range(steps):
        loss = forward_clip(model, ds[k * 7 % len(ds)])["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    return steps / ((time.perf_counter() - t0) / 60.0) if steps else math.nan
