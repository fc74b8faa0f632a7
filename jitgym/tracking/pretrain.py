"""Stage 1 of the training recipe: pretrain the detector part on single frames.

MOTR starts from a Deformable-DETR detector pretrained on COCO, MOTRv2 from YOLOX; no
pretrained weights can be fetched here, so the recipe pretrains its own: the CNN backbone, the
transformer encoder and the CenterNet-style heatmap head (which places the detection queries)
on single augmented frames of the synthetic training split, with the heatmap loss only, at a
large batch and learning rate (the setting in which a dense head learns fast on a CPU). Stage 2
(:func:`jitgym.tracking.train.train` with ``init_detector``) loads these weights into every
preset alike (JitTrack and the MOTR baseline both start from the same detector, as in the
paper) and trains the whole tracker on clips.

``jitgym track pretrain --out runs/track/detector`` writes ``detector.pt``: the state dict of
the detector modules, with the model config it was trained under and the training provenance.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from jitgym.tracking.data.clips import ClipSamplerConfig, MotClipDataset
from jitgym.tracking.data.motchallenge import read_motchallenge_split
from jitgym.tracking.model.clip_forward import clip_images
from jitgym.tracking.model.config import ModelConfig, TrackerConfig, model_config_from_dict
from jitgym.tracking.model.heatmap import heatmap_loss
from jitgym.tracking.model.model import JitTrackModel

DETECTOR_PREFIXES = ("backbone.", "encoder.", "center_head.", "level_embed")
"""State-dict keys of the detector part (what stage 1 trains and stage 2 loads)."""


@dataclass(frozen=True)
class PretrainConfig:
    """Stage-1 settings (the YAML keys of ``jitgym track pretrain --config``)."""

    data_root: str = "data/jit"
    train_split: str = "train"
    out_dir: str = "runs/track/detector"
    steps: int = 1500
    batch_size: int = 8
    lr: float = 2e-3
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    seed: int = 0
    threads: int = 2
    max_minutes: float | None = None
    log_every: int = 25

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "threads", "log_every"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr!r}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ValueError(f"max_minutes must be > 0, got {self.max_minutes!r}")


def detector_state(model: JitTrackModel) -> dict[str, torch.Tensor]:
    """The detector part of ``model``'s state dict."""
    return {k: v for k, v in model.state_dict().items() if k.startswith(DETECTOR_PREFIXES)}


def load_detector(model: JitTrackModel, path: str | Path) -> dict:
    """Load stage-1 weights from ``path`` into ``model``; returns the file's metadata.

    Raises ValueError when the file is not a detector checkpoint or was trained under another
    :class:`ModelConfig` (the shapes would not fit).
    """
    path = Path(path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        raise ValueError(f"{path}: not a readable detector checkpoint ({exc})") from exc
    if not isinstance(blob, dict) or blob.get("format") != "jitgym-detector":
        raise ValueError(f"{path}: not a jitgym detector checkpoint (jitgym track pretrain)")
    try:
        stored = model_config_from_dict(blob["model_config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: bad model config in the detector header ({exc})") from exc
    if stored != model.config.model:
        raise ValueError(
            f"{path}: trained for model config {blob['model_config']}, the model has "
            f"{dataclasses.asdict(model.config.model)}"
        )
    missing = set(detector_state(model)) - set(blob["state_dict"])
    if missing:
        raise ValueError(f"{path}: lacks detector weights {sorted(missing)[:5]}")
    model.load_state_dict(blob["state_dict"], strict=False)
    return blob.get("meta", {})


def pretrain_detector(
    cfg: PretrainConfig, model_config: ModelConfig | None = None, progress: bool = True
) -> Path:
    """Train the detector part per ``cfg``; returns the path of ``out_dir/detector.pt``."""
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    tracker_config = TrackerConfig(model=model_config or ModelConfig())
    model = JitTrackModel(tracker_config).train()
    params = [p for n, p in model.named_parameters() if n.startswith(DETECTOR_PREFIXES)]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sequences = read_motchallenge_split(Path(cfg.data_root) / cfg.train_split)
    dataset = MotClipDataset(sequences, ClipSamplerConfig(clip_length=1, seed=cfg.seed))
    rng = np.random.default_rng(cfg.seed)
    device = torch.device("cpu")
    (out / "pretrain_config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2))
    t0 = time.perf_counter()
    bar = tqdm(total=cfg.steps, desc="pretrain detector", disable=not progress)
    running = None
    step = 0
    losses: list[float] = []
    while step < cfg.steps:
        # Cosine decay to 5 % of the learning rate over the run.
        lr = cfg.lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * step / cfg.steps)))
        for group in optimizer.param_groups:
            group["lr"] = lr
        dataset.set_epoch(step)
        frames = [dataset[int(i)][0] for i in rng.integers(len(dataset), size=cfg.batch_size)]
        images = clip_images(frames, tracker_config, device)
        heat = model.encode(images).heatmap
        total = heat.logits.sum() * 0.0
        n_obj = 0
        for t, frame in enumerate(frames):
            boxes = torch.as_tensor(frame["boxes"], dtype=torch.float32).reshape(-1, 4)
            total = total + heatmap_loss(heat.frame(t), boxes)
            n_obj += boxes.shape[0]
        loss = total / max(n_obj, 1)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        optimizer.step()
        step += 1
        value = float(loss.detach())
        losses.append(value)
        running = value if running is None else 0.95 * running + 0.05 * value
        bar.update()
        if step % cfg.log_every == 0:
            bar.set_postfix(loss=f"{running:.3f}", lr=f"{lr:.1e}")
        if cfg.max_minutes is not None and time.perf_counter() - t0 > 60 * cfg.max_minutes:
            break
    bar.close()
    elapsed = time.perf_counter() - t0
    path = out / "detector.pt"
    torch.save(
        {
            "format": "jitgym-detector",
            "model_config": dataclasses.asdict(tracker_config.model),
            "state_dict": detector_state(model),
            "meta": {
                "pretrain_config": dataclasses.asdict(cfg),
                "steps": step,
                "elapsed_s": round(elapsed, 1),
                "hardware": f"{platform.machine()} {torch.get_num_threads()} threads",
                "final_loss": float(np.mean(losses[-50:])),
                "first_loss": float(np.mean(losses[:10])),
            },
        },
        path,
    )
    return path
