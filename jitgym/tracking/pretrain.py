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
Every ``checkpoint_every`` steps, and when the run ends or stops at ``max_minutes``, it also
writes ``resume.pt`` (weights, optimiser, both random generators, the losses so far), so that
``--resume`` continues a stopped run exactly where it stopped: the same batches, the same
learning rates, the same weights as one uninterrupted run. A run resumed in several parts records
each part's steps, seconds and hardware in the detector's ``meta["segments"]``.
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
from jitgym.tracking.model.checkpoint import check_resume_settings
from jitgym.tracking.model.clip_forward import clip_images
from jitgym.tracking.model.config import ModelConfig, TrackerConfig, model_config_from_dict
from jitgym.tracking.model.heatmap import heatmap_loss
from jitgym.tracking.model.model import JitTrackModel, check_backbone_precision

DETECTOR_PREFIXES = ("backbone.", "encoder.", "center_head.", "level_embed")
"""State-dict keys of the detector part (what stage 1 trains and stage 2 loads)."""
DECODER_ONLY_FIELDS = (
    "dec_layers",
    "num_det_queries",
    "heatmap_query_init",
    "spatial_prior",
    "heatmap_attention",
    "dropout",
    "appearance_dim",
    "appearance_crop",
)
""":class:`ModelConfig` fields that no detector weight depends on (the decoder's and the later
heads' sizes, the cross-attention aids, dropout), so a stage-1 detector loads into a model that
differs from it in these (a smaller decoder, say)."""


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
    checkpoint_every: int = 500
    backbone_precision: str = "float32"
    """``"float32"`` or ``"bfloat16"`` (mixed precision in the CNN backbone only, see
    :data:`~jitgym.tracking.model.config.BACKBONE_PRECISIONS`)."""

    def __post_init__(self) -> None:
        check_backbone_precision(self.backbone_precision)
        for name in ("steps", "batch_size", "threads", "log_every", "checkpoint_every"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr!r}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ValueError(f"max_minutes must be > 0, got {self.max_minutes!r}")


RESUME_FILE = "resume.pt"
"""The resumable state of a stage-1 run, in its ``out_dir``."""
RESUMABLE_CHANGES = ("max_minutes", "threads", "log_every", "checkpoint_every", "out_dir")
""":class:`PretrainConfig` fields a resumed run may change; any other change is refused (it
would make the resumed run a different one)."""


def _load_tagged(path: Path, fmt: str, what: str) -> dict:
    """The dict saved at ``path`` whose ``"format"`` is ``fmt``; ValueError naming ``what``
    the file should have been when it cannot be read or is something else."""
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        raise ValueError(f"{path}: not a readable {what} ({exc})") from exc
    if not isinstance(blob, dict) or blob.get("format") != fmt:
        raise ValueError(f"{path}: not a jitgym {what} (jitgym track pretrain)")
    return blob


def detector_state(model: JitTrackModel) -> dict[str, torch.Tensor]:
    """The detector part of ``model``'s state dict."""
    return {k: v for k, v in model.state_dict().items() if k.startswith(DETECTOR_PREFIXES)}


def load_detector(model: JitTrackModel, path: str | Path) -> dict:
    """Load stage-1 weights from ``path`` into ``model``; returns the file's metadata.

    Raises ValueError when the file is not a detector checkpoint or was trained under a
    :class:`ModelConfig` that differs in more than :data:`DECODER_ONLY_FIELDS` (the shapes
    would not fit).
    """
    path = Path(path)
    blob = _load_tagged(path, "jitgym-detector", "detector checkpoint")
    try:
        stored = model_config_from_dict(blob["model_config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: bad model config in the detector header ({exc})") from exc
    differ = [
        f.name
        for f in dataclasses.fields(stored)
        if f.name not in DECODER_ONLY_FIELDS
        and getattr(stored, f.name) != getattr(model.config.model, f.name)
    ]
    if differ:
        raise ValueError(
            f"{path}: trained for model config {blob['model_config']}, the model differs in "
            f"detector fields {differ} (only {list(DECODER_ONLY_FIELDS)} may differ)"
        )
    missing = set(detector_state(model)) - set(blob["state_dict"])
    if missing:
        raise ValueError(f"{path}: lacks detector weights {sorted(missing)[:5]}")
    model.load_state_dict(blob["state_dict"], strict=False)
    return blob.get("meta", {})


def _load_resume(path: Path, cfg: PretrainConfig, model_config: ModelConfig) -> dict:
    """The state in ``path``, checked against the run being resumed."""
    state = _load_tagged(path, "jitgym-pretrain-resume", "stage-1 resume file")
    # Files written before the precision switch ran the backbone in float32.
    stored = {"backbone_precision": "float32", **state["pretrain_config"]}
    check_resume_settings(path, stored, dataclasses.asdict(cfg), RESUMABLE_CHANGES)
    if state["model_config"] != dataclasses.asdict(model_config):
        raise ValueError(
            f"{path}: started for model config {state['model_config']}, resuming with "
            f"{dataclasses.asdict(model_config)}"
        )
    return state


def pretrain_detector(
    cfg: PretrainConfig,
    model_config: ModelConfig | None = None,
    progress: bool = True,
    resume: bool = False,
) -> Path:
    """Train the detector part per ``cfg``; returns the path of ``out_dir/detector.pt``.

    ``resume``: continue the run in ``out_dir/resume.pt`` (see the module notes) when it
    exists; without it a run starts from step 0. A run already at ``cfg.steps`` only rewrites
    ``detector.pt``.

    Raises:
        ValueError: the resume file is not one, or was started with other settings.
    """
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    tracker_config = TrackerConfig(model=model_config or ModelConfig())
    resume_path = out / RESUME_FILE
    saved = (
        _load_resume(resume_path, cfg, tracker_config.model)
        if resume and resume_path.exists()
        else None
    )
    torch.manual_seed(cfg.seed)
    model = JitTrackModel(tracker_config).train()
    model.backbone_autocast = check_backbone_precision(cfg.backbone_precision)
    params = [p for n, p in model.named_parameters() if n.startswith(DETECTOR_PREFIXES)]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sequences = read_motchallenge_split(Path(cfg.data_root) / cfg.train_split)
    dataset = MotClipDataset(sequences, ClipSamplerConfig(clip_length=1, seed=cfg.seed))
    rng = np.random.default_rng(cfg.seed)
    step = 0
    losses: list[float] = []
    segments: list[dict] = []
    running = None
    if saved is not None:
        model.load_state_dict(saved["state_dict"], strict=False)
        optimizer.load_state_dict(saved["optimizer"])
        rng.bit_generator.state = saved["numpy_rng"]
        torch.set_rng_state(saved["torch_rng"])
        step, losses, segments = int(saved["step"]), list(saved["losses"]), list(saved["segments"])
        running = saved["running_loss"]
    device = torch.device("cpu")
    (out / "pretrain_config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2))
    hardware = f"{platform.machine()} {torch.get_num_threads()} threads"
    t0 = time.perf_counter()
    first_step = step

    def all_segments() -> list[dict]:
        """The earlier runs' segments and this run's so far (steps, seconds, hardware)."""
        if step == first_step:
            return list(segments)
        seconds = round(time.perf_counter() - t0, 1)
        return [*segments, {"steps": [first_step, step], "seconds": seconds, "hardware": hardware}]

    def save_resume() -> None:
        tmp = resume_path.with_suffix(".tmp")
        torch.save(
            {
                "format": "jitgym-pretrain-resume",
                "pretrain_config": dataclasses.asdict(cfg),
                "model_config": dataclasses.asdict(tracker_config.model),
                "step": step,
                "state_dict": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "numpy_rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "losses": losses,
                "running_loss": running,
                "segments": all_segments(),
            },
            tmp,
        )
        tmp.replace(resume_path)

    bar = tqdm(total=cfg.steps, initial=step, desc="pretrain detector", disable=not progress)
    while step < cfg.steps:
        # Cosine decay to 5 % of the learning rate over the run.
        lr = float(cfg.lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * step / cfg.steps))))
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
        if step % cfg.checkpoint_every == 0 and step < cfg.steps:
            save_resume()
        if cfg.max_minutes is not None and time.perf_counter() - t0 > 60 * cfg.max_minutes:
            break
    bar.close()
    save_resume()
    segments = all_segments()
    path = out / "detector.pt"
    torch.save(
        {
            "format": "jitgym-detector",
            "model_config": dataclasses.asdict(tracker_config.model),
            "state_dict": detector_state(model),
            "meta": {
                "pretrain_config": dataclasses.asdict(cfg),
                "steps": step,
                "elapsed_s": round(sum(seg["seconds"] for seg in segments), 1),
                "segments": segments,
                "hardware": hardware,
                "final_loss": float(np.mean(losses[-50:])) if losses else float("nan"),
                "first_loss": float(np.mean(losses[:10])) if losses else float("nan"),
            },
        },
        path,
    )
    return path
