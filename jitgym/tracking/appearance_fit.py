"""Fit the appearance (re-ID) head of a trained tracker on the frozen network.

The head (:class:`~jitgym.tracking.model.appearance.AppearanceHead`) reads a detection query's
last decoder state and its box's two mean colours. Fitting it leaves every other weight as
trained:

1. :func:`collect_appearance` decodes frames of a split without track queries (the run time's
   track-free pass) and keeps each confident detection that matches a ground-truth person
   (IoU ≥ 0.5, one to one): its decoder state, its box colours, the person.
2. :func:`train_appearance_head` trains the head with a supervised contrastive loss, each batch
   drawn from one sequence (its people are the hard negatives: similar clothes, same light).
3. :func:`verification` measures, on another split, how well the embedding's cosine similarity
   tells whether two detections up to 30 frames apart and within 3 box sizes are one person
   (ROC AUC), against the mean-colour distance of two box parts
   (:func:`~jitgym.tracking.model.runtime.colour_distance`).

``jitgym track fit-appearance --checkpoint A.pt --data data/jit/train --val data/jit_highv/val
--out-dir runs/app`` writes ``<out-dir>/<stem>.app.pt`` (the checkpoint with the head) and
``appearance.json``. The test split is never read.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.stats import rankdata
from tqdm.auto import tqdm

from jitgym.tracking.association_fit import match_people
from jitgym.tracking.data.motchallenge import (
    find_motchallenge_sequences,
    read_motchallenge_sequence,
)
from jitgym.tracking.model.appearance import (
    AppearanceHead,
    box_crops,
    supervised_contrastive_loss,
)
from jitgym.tracking.model.association import embedding_distance
from jitgym.tracking.model.frozen_network import FrozenNetwork
from jitgym.tracking.model.model import JitTrackModel
from jitgym.tracking.model.runtime import box_colours, colour_distance
from jitgym.tracking.shipped import frames_from_sequence
from jitgym.types import center_distance_cxcywh

MIN_SCORE = 0.4
"""Detections kept for fitting: track-free decoder score ≥ this (between the run time's
second-round and birth scores)."""
SCHEDULES = ("constant", "cosine")
"""Learning-rate schedules of :func:`train_appearance_head`."""
PERSON_STRIDE = 1_000_000
"""A sample's person label is ``sequence index × this + ground-truth id`` (ids are per
sequence)."""


@dataclass(frozen=True)
class AppearanceSamples:
    """Detections matched to ground-truth people (N rows): decoder states ``hidden`` (N, d),
    box colours ``colours`` (N, 6; NaN: unknown), normalised cxcywh ``boxes`` (N, 4), the
    ``person`` label (N,), the ``sequence`` index (N,), the ``frame`` number (N,) and the box
    crops ``crops`` (N, 32, 16, 3) uint8 (:func:`~jitgym.tracking.model.appearance.box_crops`,
    read by a head with a crop branch)."""

    hidden: np.ndarray
    colours: np.ndarray
    boxes: np.ndarray
    person: np.ndarray
    sequence: np.ndarray
    frame: np.ndarray
    crops: np.ndarray

    def __len__(self) -> int:
        return int(self.person.shape[0])

    def subset(self, mask: np.ndarray) -> AppearanceSamples:
        return AppearanceSamples(
            **{f.name: getattr(self, f.name)[mask] for f in dataclasses.fields(self)}
        )


@torch.inference_mode()
def collect_appearance(
    model: JitTrackModel,
    seq_dirs: Sequence[Path],
    frame_step: int = 1,
    min_score: float = MIN_SCORE,
    progress: bool = True,
) -> AppearanceSamples:
    """Samples of every ``frame_step``-th frame of the sequences ``seq_dirs`` (see the module
    notes); the frames are decoded without track queries, as the run time's track-free pass."""
    if not isinstance(frame_step, int) or frame_step < 1:
        raise ValueError(f"frame_step must be an int >= 1, got {frame_step!r}")
    model = model.eval()
    network = FrozenNetwork(model)  # for its input preprocessing
    rows: dict[str, list[np.ndarray]] = {f.name: [] for f in dataclasses.fields(AppearanceSamples)}
    bar = tqdm(seq_dirs, desc="appearance samples", unit="seq", disable=not progress)
    for s, seq_dir in enumerate(bar):
        seq = read_motchallenge_sequence(seq_dir)
        scale = np.array([seq.width, seq.height] * 2, dtype=np.float64)
        for t, rgb in enumerate(frames_from_sequence(seq_dir), start=1):
            if (t - 1) % frame_step:
                continue
            out = model.decode_frame(model.encode(network.preprocess(rgb)), 0, None)
            scores = out.logits[-1].sigmoid().float().cpu().numpy()
            boxes = out.boxes[-1].float().cpu().numpy()
            keep = np.flatnonzero(scores >= min_score)
            xywh = np.c_[boxes[keep, :2] - 0.5 * boxes[keep, 2:], boxes[keep, 2:]] * scale
            people = match_people(xywh, seq.boxes[t], seq.ids[t])
            found = keep[people >= 0]
            rows["hidden"].append(out.hidden[found].float().cpu().numpy())
            rows["colours"].append(box_colours(rgb, boxes[found]))
            rows["crops"].append(box_crops(rgb, boxes[found]))
            rows["boxes"].append(boxes[found])
            rows["person"].append(s * PERSON_STRIDE + people[people >= 0])
            rows["sequence"].append(np.full(found.size, s, dtype=np.int64))
            rows["frame"].append(np.full(found.size, t, dtype=np.int64))
    if not rows["person"] or sum(len(p) for p in rows["person"]) == 0:
        raise ValueError(f"no detection matched a ground-truth person in {len(seq_dirs)} sequences")
    return AppearanceSamples(**{k: np.concatenate(v) for k, v in rows.items()})


def train_appearance_head(
    samples: AppearanceSamples,
    d_model: int,
    dim: int = 32,
    steps: int = 3000,
    batch_size: int = 256,
    temperature: float = 0.1,
    lr: float = 1e-3,
    seed: int = 0,
    progress: bool = True,
    crop: bool = False,
    schedule: str = "constant",
) -> tuple[AppearanceHead, list[float]]:
    """A head trained on ``samples`` (supervised contrastive loss, Adam); returns it (eval
    mode) and the loss every step. ``crop``: with the crop branch
    (``ModelConfig.appearance_crop``), whose crops are mirrored left–right at random in
    training. ``schedule``: the learning rate stays ``lr`` (``"constant"``) or falls along a
    half cosine to 0 over the steps (``"cosine"``)."""
    if len(samples) < 2:
        raise ValueError(f"training an appearance head needs >= 2 samples, got {len(samples)}")
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule must be one of {SCHEDULES}, got {schedule!r}")
    for name, value, low in (("dim", dim, 1), ("steps", steps, 1), ("batch_size", batch_size, 2)):
        if not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    head = AppearanceHead(d_model, dim, crop=crop)
    hidden = torch.as_tensor(samples.hidden, dtype=torch.float32)
    colours = torch.as_tensor(samples.colours, dtype=torch.float32)
    crops = torch.as_tensor(samples.crops)
    if crop and crops.shape[0] != len(samples):
        raise ValueError(f"a crop head needs samples with crops; got {tuple(crops.shape)}")
    head.set_input_statistics(head.inputs(hidden, colours))
    person = torch.as_tensor(samples.person)
    by_sequence = [np.flatnonzero(samples.sequence == s) for s in np.unique(samples.sequence)]
    opt = torch.optim.Adam(head.parameters(), lr=lr, weight_decay=1e-4)
    sched = (
        torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
        if schedule == "cosine"
        else None
    )
    losses = []
    head.train()
    for _ in tqdm(range(steps), desc="appearance head", unit="step", disable=not progress):
        pool = by_sequence[int(rng.integers(len(by_sequence)))]
        pick = torch.as_tensor(pool)[torch.randint(len(pool), (batch_size,), generator=gen)]
        batch_crops = None
        if crop:
            batch_crops = crops[pick]
            flip = torch.rand(batch_size, generator=gen) < 0.5
            batch_crops[flip] = batch_crops[flip].flip(2)
        loss = supervised_contrastive_loss(
            head(hidden[pick], colours[pick], batch_crops), person[pick], temperature
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
        losses.append(float(loss.detach()))
    return head.eval(), losses


@torch.inference_mode()
def embed_samples(
    head: AppearanceHead, samples: AppearanceSamples, chunk: int = 4096
) -> np.ndarray:
    """The head's embeddings (N, dim) of ``samples``, ``chunk`` rows at a time."""
    head = head.eval()
    out = []
    for a in range(0, len(samples), chunk):
        crops = torch.as_tensor(samples.crops[a : a + chunk]) if head.reads_crops else None
        out.append(
            head(
                torch.as_tensor(samples.hidden[a : a + chunk], dtype=torch.float32),
                torch.as_tensor(samples.colours[a : a + chunk], dtype=torch.float32),
                crops,
            ).numpy()
        )
    return np.concatenate(out) if out else np.zeros((0, head.net[-1].out_features), np.float32)


def roc_auc(positive: np.ndarray, score: np.ndarray) -> float:
    """ROC AUC of ``score`` (N,) for the bool labels ``positive`` (N,) (Mann–Whitney, ties
    half)."""
    positive = np.asarray(positive, dtype=bool)
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"ROC AUC needs both classes, got {n_pos} positive and {n_neg} negative")
    ranks = rankdata(score)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def verification(
    head: AppearanceHead,
    samples: AppearanceSamples,
    aspect: float,
    max_gap: int = 30,
    max_distance: float = 3.0,
    anchors_per_sequence: int = 600,
    seed: int = 0,
) -> dict[str, float]:
    """How well the embedding tells one person from another among nearby detections: for
    sampled anchors, every detection 1–``max_gap`` frames later within ``max_distance`` box
    sizes; the ROC AUC of the cosine similarity and of minus the colour distance."""
    emb = embed_samples(head, samples)
    rng = np.random.default_rng(seed)
    same, emb_dist, col_dist = [], [], []
    for s in np.unique(samples.sequence):
        rows = np.flatnonzero(samples.sequence == s)
        for i in rng.choice(rows, size=min(anchors_per_sequence, rows.size), replace=False):
            gap = samples.frame[rows] - samples.frame[i]
            near = rows[(gap >= 1) & (gap <= max_gap)]
            dist = center_distance_cxcywh(samples.boxes[[i]], samples.boxes[near], aspect)[0]
            near = near[dist < max_distance]
            same.append(samples.person[near] == samples.person[i])
            emb_dist.append(embedding_distance(emb[[i]], emb[near])[0])
            col_dist.append(colour_distance(samples.colours[[i]], samples.colours[near])[0])
    same_a = np.concatenate(same)
    colour = np.nan_to_num(np.concatenate(col_dist), nan=0.5)
    return {
        "pairs": int(same_a.size),
        "same_fraction": float(same_a.mean()) if same_a.size else 0.0,
        "auc_embedding": roc_auc(same_a, -np.concatenate(emb_dist)),
        "auc_colour": roc_auc(same_a, -colour),
    }


def with_appearance_head(model: JitTrackModel, head: AppearanceHead) -> JitTrackModel:
    """A copy of ``model`` (config ``appearance_dim`` set) carrying ``head``; every other
    weight as in ``model``."""
    dim = head.net[-1].out_features
    config = model.config.replace(
        model=dataclasses.replace(
            model.config.model, appearance_dim=dim, appearance_crop=head.reads_crops
        )
    )
    out = JitTrackModel(config)
    state = {k: v for k, v in model.state_dict().items() if not k.startswith("appearance.")}
    missing, unexpected = out.load_state_dict(state, strict=False)
    if unexpected or any(not k.startswith("appearance.") for k in missing):
        raise AssertionError(f"state does not fit: missing {missing}, unexpected {unexpected}")
    out.appearance.load_state_dict(head.state_dict())
    return out.eval()


def fit_appearance(
    checkpoints: Sequence[str | Path],
    data_root: str | Path,
    val_root: str | Path,
    out_dir: str | Path,
    max_sequences: int | None = None,
    val_sequences: int = 10,
    frame_step: int = 2,
    dim: int = 32,
    steps: int = 3000,
    threads: int = 2,
    seed: int = 0,
    crop: bool = False,
    schedule: str = "constant",
) -> dict:
    """Fit a head for each checkpoint on ``max_sequences`` sequences of ``data_root`` (every
    ``frame_step``-th frame), measure :func:`verification` on ``val_sequences`` of
    ``val_root``, write ``<out_dir>/<stem>.app.pt`` per checkpoint and ``appearance.json``;
    returns that summary."""
    from jitgym.tracking.model.checkpoint import load_checkpoint, save_checkpoint

    if not checkpoints:
        raise ValueError("fit_appearance needs at least one checkpoint")
    torch.set_num_threads(threads)
    train_dirs = find_motchallenge_sequences(Path(data_root))[:max_sequences]
    val_dirs = find_motchallenge_sequences(Path(val_root))[:val_sequences]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary: dict = {
        "data": str(data_root),
        "sequences": len(train_dirs),
        "frame_step": frame_step,
        "val": str(val_root),
        "val_sequences": len(val_dirs),
        "dim": dim,
        "steps": steps,
        "seed": seed,
        "crop": crop,
        "schedule": schedule,
        "checkpoints": [],
    }
    for ckpt in checkpoints:
        loaded = load_checkpoint(Path(ckpt))
        t0 = time.perf_counter()
        train_samples = collect_appearance(loaded.model, train_dirs, frame_step)
        head, losses = train_appearance_head(
            train_samples,
            loaded.model.d_model,
            dim=dim,
            steps=steps,
            seed=seed,
            crop=crop,
            schedule=schedule,
        )
        val_samples = collect_appearance(loaded.model, val_dirs, frame_step)
        seq = read_motchallenge_sequence(val_dirs[0])
        scores = verification(head, val_samples, aspect=seq.width / seq.height)
        minutes = (time.perf_counter() - t0) / 60
        model = with_appearance_head(loaded.model, head)
        target = out_dir / f"{Path(ckpt).stem}.app.pt"
        fit_meta = {
            "data": str(data_root),
            "sequences": len(train_dirs),
            "frame_step": frame_step,
            "samples": len(train_samples),
            "dim": dim,
            "steps": steps,
            "seed": seed,
            "crop": crop,
            "schedule": schedule,
            "loss_first_100": float(np.mean(losses[:100])),
            "loss_last_100": float(np.mean(losses[-100:])),
            "loss_tenths": [round(float(np.mean(c)), 4) for c in np.array_split(losses, 10)],
            "minutes": round(minutes, 2),
            "threads": threads,
            "verification": {"val": str(val_root), "sequences": len(val_dirs), **scores},
        }
        save_checkpoint(target, model, meta={**loaded.meta, "appearance_fit": fit_meta})
        summary["checkpoints"].append({"checkpoint": str(ckpt), "out": str(target), **fit_meta})
    (out_dir / "appearance.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return summary
