"""Typed, frozen configuration of the JitTrack model, its training losses and its runtime.

One frozen dataclass per component, composed into :class:`TrackerConfig`. Every paper component
is a switch on :class:`TrackerConfig`, so one code path runs the MOTR baseline (all off), each
ablation row and full JitTrack:

=========================  ==================================================================
switch                     paper component
=========================  ==================================================================
``sqr``                    semantic query refinement (dilution strength ``sqr_dilution`` = λ)
``mar``                    motion-aware query rectification + nuclear-norm loss
``denoising="motion"``     motion-inspired denoising training (MIDT)
``denoising="gaussian"``   Gaussian box denoising (DN-DETR / DTS style), the comparison row
``drift_loss``             jitter-aware drift weight ``W_drift`` on the box loss terms
=========================  ==================================================================

CPU-convergence aids shared by every preset (they are not paper components, so the baseline
keeps them too and the ablation compares like with like): detection-query reference boxes seeded
from the top-K peaks of a CenterNet-style heatmap (``ModelConfig.heatmap_query_init``, DINO's
"mixed query selection"); a Gaussian spatial prior (``spatial_prior``, SMCA-style) and a
heatmap guidance term (``heatmap_attention``) on the decoder's cross-attention logits; stride-8
tokens in the decoder memory (``fine_memory``); and the decoder's attention pointer (always on,
see ``decoder.py``). Without the last three a from-scratch decoder learned to copy a track's
old box instead of following the object within our CPU budgets.

Coordinates everywhere in the model: boxes are ``(cx, cy, w, h)`` normalised by the model image
width / height, so every coordinate lies in ``[0, 1]``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

BACKBONE_PRECISIONS = ("float32", "bfloat16")
"""What a training run may run the CNN backbone in (``backbone_precision`` of
:class:`~jitgym.tracking.pretrain.PretrainConfig` and :class:`~jitgym.tracking.train.TrainConfig`,
checked by :func:`~jitgym.tracking.model.model.check_backbone_precision`): float32, or bfloat16
mixed precision (``torch.autocast``; on this project's 2-core AVX-512 BF16 CPU a stage-1 step is
1.26x and a stage-2 step 1.11x faster)."""

DenoisingKind = Literal["none", "gaussian", "motion"]
DENOISING_KINDS: tuple[str, ...] = ("none", "gaussian", "motion")


def _check_range(name: str, value: float, low: float, high: float, *, closed: bool = True) -> None:
    ok = low <= value <= high if closed else low < value < high
    if not ok or (isinstance(value, float) and math.isnan(value)):
        bracket = f"[{low}, {high}]" if closed else f"({low}, {high})"
        raise ValueError(f"{name}={value!r} is outside the accepted range {bracket}")


def check_feature_names(label: str, names: Any, catalogue: tuple[str, ...]) -> tuple[str, ...]:
    """``names`` as a tuple, if they are distinct features of ``catalogue`` ending with
    ``bias``; else ValueError ``"<label><names> must be ..."``."""
    if (
        not isinstance(names, (list, tuple))
        or not all(isinstance(n, str) for n in names)
        or len(set(names)) != len(names)
        or not set(names) <= set(catalogue)
        or not names
        or names[-1] != "bias"
    ):
        raise ValueError(
            f"{label}{names!r} must be distinct names of {catalogue}, the last one 'bias'"
        )
    return tuple(names)


def _check_feature_names(config: Any, name: str, catalogue: tuple[str, ...]) -> None:
    """Field ``name`` of ``config`` must name distinct features of ``catalogue``, ending with
    ``bias``; stored as a tuple of str."""
    names = check_feature_names(f"{name}=", getattr(config, name), catalogue)
    object.__setattr__(config, name, names)


def score_weight_count(n_features: int, hidden: int) -> int:
    """How many numbers a revival network over ``n_features`` features with ``hidden`` tanh
    units holds: the input mean and scale (2F), the hidden weights and biases (HF + H) and
    the output weights and bias (H + 1)."""
    return 2 * n_features + hidden * n_features + 2 * hidden + 1


def _check_weights(config: Any, name: str, features: tuple[str, ...], hidden: int) -> None:
    """Field ``name`` of ``config`` must be empty or the :func:`score_weight_count` finite
    numbers of a network over ``features`` with ``hidden`` units; stored as a tuple of floats."""
    weights = getattr(config, name)
    count = score_weight_count(len(features), hidden)
    if (
        not isinstance(weights, (list, tuple))
        or len(weights) not in (0, count)
        or not all(
            isinstance(w, (int, float)) and not isinstance(w, bool) and math.isfinite(w)
            for w in weights
        )
    ):
        raise ValueError(
            f"{name}={weights!r} must be empty or hold {count} finite numbers, a {hidden}-unit "
            f"network over the {len(features)} features {features} (2F + HF + 2H + 1)"
        )
    n = len(features)
    if weights and min(weights[n : 2 * n]) <= 0:
        raise ValueError(
            f"{name}: the input scales of a network score (values {n}–{2 * n - 1}) must be > 0, "
            f"got {tuple(weights[n : 2 * n])}"
        )
    object.__setattr__(config, name, tuple(float(w) for w in weights))


def _check_int(name: str, value: int, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name}={value!r} must be an int in [{low}, {high}]")
    _check_range(name, value, low, high)


def _check_int_triple(name: str, value: Any, low: int, high: int, what: str) -> None:
    if len(value) != 3:
        raise ValueError(f"{name}={value!r} must hold 3 ints ({what})")
    for i, item in enumerate(value):
        _check_int(f"{name}[{i}]", item, low, high)


@dataclass(frozen=True)
class ModelConfig:
    """Network sizes. The defaults run at about 10-15 ms per 256×144 frame on 2 CPU threads."""

    image_width: int = 256
    """Model input width in pixels; a multiple of 16 (the encoder stride)."""
    image_height: int = 144
    """Model input height in pixels; a multiple of 16."""
    backbone_channels: tuple[int, int, int] = (16, 32, 64)
    """Output channels of the stride-2, stride-4 and stride-8 CNN stages (stride 16 is d_model)."""
    backbone_blocks: tuple[int, int, int] = (2, 3, 1)
    """Residual blocks after the stride-4, stride-8 and stride-16 downsampling convolutions.
    checkpoints of tracker networks 1 have (1, 1, 1): a header without this key loads as that
    (:data:`LEGACY_DEFAULTS`)."""
    d_model: int = 96
    """Transformer width (query and token dimension)."""
    num_heads: int = 4
    """Attention heads in every attention layer; must divide d_model."""
    ffn_dim: int = 192
    """Hidden width of the transformer feed-forward blocks."""
    enc_layers: int = 2
    """Transformer encoder layers over the stride-16 tokens (16×9 = 144 at 256×144)."""
    dec_layers: int = 3
    """DETR decoder layers; each one refines the boxes and is supervised (auxiliary losses)."""
    num_det_queries: int = 60
    """Fresh detection queries per frame (300 in the paper; few objects per frame here)."""
    heatmap_stride: int = 4
    """Stride of the centre heatmap (4 or 8); the decoder's fine memory stays at stride 8."""
    heatmap_query_init: bool = True
    """Seed detection-query reference boxes from the top-K centre-heatmap peaks (mixed query
    selection: positions from the heatmap, content learned). False: learned reference boxes."""
    fine_memory: bool = True
    """Decoder memory also holds the stride-8 features (H/8 · W/8 tokens) besides the encoder's
    stride-16 tokens: finer localisation for box refinement from displaced references."""
    spatial_prior: bool = True
    """Add a Gaussian log-prior around each query's reference box to the cross-attention logits."""
    heatmap_attention: bool = True
    """Add ``g_h log(p + 0.01)`` of the (detached) centre heatmap to the cross-attention logits,
    steering attention to object centres (with the attention pointer this lets the decoder
    re-localise a displaced reference box early in training)."""
    dropout: float = 0.0
    """Dropout in the transformer blocks (0 for the small synthetic set)."""
    appearance_dim: int = 0
    """Size of the appearance (re-ID) embedding (:class:`~.appearance.AppearanceHead`), fitted
    after training on the frozen tracker by ``jitgym track fit-appearance``; 0: no head (what
    ``jitgym track train`` builds)."""
    appearance_crop: bool = False
    """The appearance head also reads a 32×16 RGB crop of each box through a small CNN
    (:class:`~.appearance.CropEncoder`; ``fit-appearance --crop``)."""

    def __post_init__(self) -> None:
        for name in ("image_width", "image_height"):
            value = getattr(self, name)
            _check_int(name, value, 32, 4096)
            if value % 16:
                raise ValueError(f"{name}={value} must be a multiple of 16 (the encoder stride)")
        _check_int_triple(
            "backbone_channels",
            self.backbone_channels,
            4,
            1024,
            "stride-2, stride-4, stride-8 stages",
        )
        _check_int_triple(
            "backbone_blocks", self.backbone_blocks, 0, 16, "residual blocks at stride 4, 8 and 16"
        )
        _check_int("d_model", self.d_model, 8, 1024)
        _check_int("num_heads", self.num_heads, 1, 64)
        if self.d_model % self.num_heads:
            raise ValueError(
                f"d_model={self.d_model} must be divisible by num_heads={self.num_heads}"
            )
        if self.d_model % 8:
            raise ValueError(f"d_model={self.d_model} must be a multiple of 8 (sine box embedding)")
        _check_int("ffn_dim", self.ffn_dim, 8, 8192)
        _check_int("enc_layers", self.enc_layers, 0, 12)
        _check_int("dec_layers", self.dec_layers, 1, 12)
        cells = (self.image_width // 8) * (self.image_height // 8)
        _check_int("num_det_queries", self.num_det_queries, 1, cells)
        _check_range("dropout", self.dropout, 0.0, 0.9)
        _check_int("appearance_dim", self.appearance_dim, 0, 1024)
        if self.heatmap_stride not in (4, 8):
            raise ValueError(f"heatmap_stride={self.heatmap_stride!r} must be 4 or 8")

    @property
    def image_wh(self) -> tuple[int, int]:
        """(width, height) of the model input in pixels."""
        return (self.image_width, self.image_height)


@dataclass(frozen=True)
class DenoisingConfig:
    """Parameters of the denoising queries (used when ``TrackerConfig.denoising != "none"``).

    Motion-inspired (MIDT), one simulated camera jitter per group, shared by all boxes in it:
    yaw ``x' = x + (1 + ε_i) λ₁ w``, pitch ``y' = y + (1 + ε_i) λ₂ h`` with ``λ₁, λ₂ ~
    U[-motion_shift_max, motion_shift_max]`` per group and ``ε_i ~ U[-ε, ε]`` per box (the
    paper's "random perturbation ratio"); roll rotates the centre about the image centre in pixel
    space by ``θ ~ U[-Θ, Θ]`` per group plus a per-box residual of up to ``ε·(w, h)``.

    Gaussian (DTS / DN-DETR style), independent per box: ``cx += N(0, σ_c) w``, ``cy += N(0, σ_c)
    h``, ``w, h *= exp(N(0, σ_s))``.
    """

    num_groups: int = 2
    """Denoising groups per frame; each holds one noised copy of every ground-truth box."""
    epsilon: float = 0.1
    """ε, the random perturbation ratio (paper: 0.1)."""
    roll_max_rad: float = math.pi / 30
    """Θ, maximum roll rotation in radians (paper: π/30 = 6°)."""
    motion_shift_max: float = 0.5
    """Bound of λ₁, λ₂ (yaw / pitch shift in box widths / heights; not given in the paper)."""
    gaussian_center_std: float = 0.2
    """σ_c of the Gaussian variant, in box widths / heights."""
    gaussian_size_std: float = 0.2
    """σ_s of the Gaussian variant, log-scale of width and height."""

    def __post_init__(self) -> None:
        _check_int("num_groups", self.num_groups, 1, 32)
        _check_range("epsilon", self.epsilon, 0.0, 1.0)
        _check_range("roll_max_rad", self.roll_max_rad, 0.0, math.pi / 2)
        _check_range("motion_shift_max", self.motion_shift_max, 0.0, 5.0)
        _check_range("gaussian_center_std", self.gaussian_center_std, 0.0, 5.0)
        _check_range("gaussian_size_std", self.gaussian_size_std, 0.0, 2.0)


@dataclass(frozen=True)
class LossConfig:
    """Loss weights. Total ``L = L_drift + w_nuc L_nuc + w_dn L_dn + w_hm L_heatmap`` with
    ``L_drift = w_cls L_cls + W_drift (w_l1 L_l1 + w_giou L_giou)`` summed over decoder layers.
    """

    cls_weight: float = 2.0
    """λ_cls on the sigmoid focal classification loss (also the matching cost weight)."""
    l1_weight: float = 5.0
    """λ_bbox on the L1 box loss in normalised cxcywh (also the matching cost weight)."""
    giou_weight: float = 2.0
    """λ_giou on the 1 - GIoU loss (also the matching cost weight)."""
    focal_alpha: float = 0.25
    """α of the sigmoid focal loss."""
    focal_gamma: float = 2.0
    """γ of the sigmoid focal loss."""
    nuc_weight: float = 1.0
    """Weight of the nuclear-norm loss ‖B_m‖_* (paper: 1). Only with ``mar``."""
    dn_weight: float = 25.0
    """Weight of the L2 denoising reconstruction loss. The L2 term is in normalised units; with
    25 its gradient at a 0.1 error (2·0.1·25 = 5) equals that of the L1 term (λ_bbox = 5)."""
    heatmap_weight: float = 1.0
    """Weight of the CenterNet heatmap loss (focal on centres + L1 on log-size and offset)."""
    drift_alpha: float = 1.0
    """α of ``W_drift = 1 + α · min(d / s, drift_cap)`` where ``d`` is the displacement in pixels
    of the object's box centre since the previous frame of the clip and ``s = sqrt(w h)`` its
    size in pixels (objects new in the clip get 1). Only with ``drift_loss``."""
    drift_cap: float = 2.0
    """Cap on the normalised displacement, so ``W_drift ∈ [1, 1 + α·cap]``."""
    drift_mean_one: bool = False
    """Divide each clip's ``W_drift`` by its mean over the clip's objects (every frame), so
    the box terms keep the total weight they have without the drift loss and the weight only
    moves toward the objects (and frames) that moved most. Off, ``W_drift`` averages about 2
    on the training split (strides 1–3), which doubles the box terms against the
    classification term. Only with ``drift_loss``."""
    track_quality_iou: float = 0.5
    """Quality-aware scores of track queries: a track query's classification target is
    ``min(IoU / track_quality_iou, 1)`` with the IoU of its (detached) box to its object, so a
    track that drifted off its object scores low and dies at run time instead of living on with
    a confident score (MOTR's hard target 1). 0 gives the hard target. Detection queries keep
    the hard target."""
    free_det_weight: float = 1.0
    """Weight of the track-free detection loss (not in the paper or MOTR): every
    clip frame that has track queries is decoded a second time without them, and that pass's
    detection queries are matched (Hungarian) to *all* the frame's objects and trained with the
    same focal / L1 / GIoU terms (drift-weighted with ``drift_loss``).
    :class:`~.runtime.DetectionRuleTracker` reports the track-free pass's detections in every
    frame, while MOTR's loss trains that pass only on a clip's first frame (tracked objects are
    background for detection queries when tracks are present). 0 turns it off (checkpoints
    stored without this field were trained without it: :data:`LEGACY_DEFAULTS`)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "drift_mean_one":
                if not isinstance(value, bool):
                    raise ValueError(f"drift_mean_one={value!r} must be a bool")
                continue
            _check_range(f.name, value, 0.0, 1e4)
        _check_range("focal_alpha", self.focal_alpha, 0.0, 1.0)
        _check_range("focal_gamma", self.focal_gamma, 0.0, 10.0)
        _check_range("drift_cap", self.drift_cap, 0.0, 100.0)
        _check_range("track_quality_iou", self.track_quality_iou, 0.0, 1.0)


@dataclass(frozen=True)
class QIMConfig:
    """Query interaction between frames in training (MOTR ``QueryInteractionModule``)."""

    keep_iou: float = 0.2
    """A track (or newly matched detection) propagates only if its box has IoU > this with its
    ground truth (MOTR: 0.5; lower keeps poorly placed tracks, so the model learns to recover
    them and, with quality-aware scores, to score them low)."""
    drop_prob: float = 0.2
    """Probability of dropping each true track before propagation (MOTR: 0.1). A dropped
    object is new again next frame, so detection queries keep learning to fire on objects
    that no track holds, also late in a clip when most objects are tracked."""
    false_track_prob: float = 0.3
    """Per kept track, probability of inserting one false track: the unmatched detection query
    whose box overlaps that track most (a hard negative, trained as background next frame)."""
    ref_noise_prob: float = 0.0
    """Probability, per propagation, of perturbing the track queries' reference boxes as a
    camera jerk would: one shift shared by all tracks, uniform in ``±ref_shift`` times the
    tracks' median box size (x and y), plus per-track Gaussian noise of ``ref_jitter`` box sizes
    and a log-normal size change of σ ``ref_jitter``. Off by default: MOTR has no such noise,
    and in the baseline it would stand in for what the paper credits to motion-inspired
    denoising; an option for experiments."""
    ref_shift: float = 1.0
    """Half-range of the shared shift, in median box sizes."""
    ref_jitter: float = 0.15
    """σ of the per-track centre noise (box sizes) and of the log size change."""

    def __post_init__(self) -> None:
        _check_range("keep_iou", self.keep_iou, 0.0, 1.0)
        _check_range("ref_noise_prob", self.ref_noise_prob, 0.0, 1.0)
        _check_range("ref_shift", self.ref_shift, 0.0, 10.0)
        _check_range("ref_jitter", self.ref_jitter, 0.0, 10.0)
        _check_range("drop_prob", self.drop_prob, 0.0, 1.0)
        _check_range("false_track_prob", self.false_track_prob, 0.0, 1.0)


REVIVAL_FEATURES: tuple[str, ...] = (
    "distance",
    "log1p_distance",
    "iou",
    "colour",
    "abs_log_height_ratio",
    "age",
    "age_x_log1p_distance",
    "bias",
)
"""The geometric and colour features of a (birth, remembered lost track) pair
(:func:`~.association.revival_features`): the centre distance in box sizes (``sqrt(w h)`` of
the larger box), its ``log1p``, the IoU, the colour distance of the upper / lower box parts
(0.5 where unknown), ``|log(h_birth / h_lost)|``, the frames since the track was lost (0: lost
this frame), that age times ``log1p(distance)`` (a gate that widens with time), and 1."""

REVIVAL_FEATURE_CATALOGUE: tuple[str, ...] = REVIVAL_FEATURES + (
    "predicted_distance",
    "log1p_predicted_distance",
    "predicted_iou",
    "age_x_log1p_predicted_distance",
    "log1p_speed",
    "embedding_distance",
)
"""Every feature the revival network may read (:attr:`DetectionRuleConfig.revive_feature_names`
picks its own, in order): :data:`REVIVAL_FEATURES`, then the centre distance in box sizes to
the lost track's box moved on by its image velocity (``velocity_gain``) for the frames since it
was last seen, its ``log1p``, the IoU with that box, the age times that ``log1p``, ``log1p`` of
the track's speed in box sizes per frame, and the cosine distance (0–2; 1 where unknown) of the
birth's appearance embedding to the lost track's running mean (needs a checkpoint with an
:class:`~.appearance.AppearanceHead`)."""

RULES: tuple[str, ...] = ("motr", "detections")
"""The tracker run times: ``motr`` (:class:`MotrRuleConfig`, MOTR's published track-query rule)
and ``detections`` (:class:`DetectionRuleConfig`, the detection-reporting rule)."""


@dataclass(frozen=True)
class RuntimeConfig:
    """What both tracker run times read: births, deaths by misses, the output filter's area
    and the one-object-one-track rules. Use a rule's own config, :class:`MotrRuleConfig` or
    :class:`DetectionRuleConfig`; ``rule`` names it in a checkpoint header."""

    rule: ClassVar[str] = ""

    birth_score: float = 0.7
    """A detection query with score ≥ this starts a new track."""
    miss_tolerance: int = 5
    """Consecutive missed frames at which a track dies."""
    min_area_px: float = 16.0
    """Tracks whose box is smaller than this (input-image pixels²) are not reported (MOTR uses
    100 px² at 1080p; objects here are 10-40 px tall at 256×144)."""
    max_tracks: int = 64
    """Upper bound on live tracks: births beyond it are skipped (best-scoring born first)."""
    duplicate_iou: float = 0.7
    """Two boxes overlapping by IoU > this are one object held twice: the lower-scoring one is
    dropped. 1 turns it off."""
    birth_iou: float = 0.5
    """A detection overlapping a live track's box by IoU > this is that track, not a birth
    (MOTR's detection queries learn this; the rule covers what they miss). 1 turns it off."""

    def __post_init__(self) -> None:
        if type(self) is RuntimeConfig:
            raise TypeError(
                "RuntimeConfig holds the fields both run times read; construct MotrRuleConfig "
                "or DetectionRuleConfig"
            )
        _check_range("birth_score", self.birth_score, 0.0, 1.0, closed=False)
        _check_int("miss_tolerance", self.miss_tolerance, 1, 10_000)
        _check_range("min_area_px", self.min_area_px, 0.0, 1e8)
        _check_int("max_tracks", self.max_tracks, 1, 10_000)
        _check_range("duplicate_iou", self.duplicate_iou, 0.0, 1.0)
        _check_range("birth_iou", self.birth_iou, 0.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields and ``rule`` (the checkpoint header form)."""
        return {"rule": self.rule, **_to_plain(dataclasses.asdict(self))}


@dataclass(frozen=True)
class MotrRuleConfig(RuntimeConfig):
    """MOTR's ``RuntimeTrackerBase`` and output filter: track queries report their own boxes
    and scores. A detection query with score ≥ ``birth_score`` (not overlapping a live track by
    IoU > ``birth_iou``) starts a track; a track's miss counter resets when its score ≥
    ``birth_score`` and grows when it is < ``death_score``; at ``miss_tolerance`` misses it
    dies. No camera-motion compensation, no lost-track memory, no appearance."""

    rule: ClassVar[str] = "motr"

    death_score: float = 0.5
    """A track whose score stays below this for ``miss_tolerance`` frames dies."""
    output_score: float = 0.7
    """Tracks are reported only while their score ≥ this."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_range("death_score", self.death_score, 0.0, 1.0, closed=False)
        _check_range("output_score", self.output_score, 0.0, 1.0, closed=False)
        if self.death_score > self.birth_score:
            raise ValueError(
                f"death_score={self.death_score} must not exceed birth_score={self.birth_score}"
            )


@dataclass(frozen=True)
class DetectionRuleConfig(RuntimeConfig):
    """The detection-reporting rule: every frame is decoded with the track queries and once
    without them (the track-free pass); the track-free pass's detections are reported under the
    ids of the tracks they match.

    Each frame: (1) detections with score ≥ ``birth_score`` (of two overlapping by IoU >
    ``duplicate_iou`` the better) are matched one to one to the live tracks (Hungarian on an
    IoU blend ≥ ``confirm_iou``, less ``match_appearance`` × the embedding distance); (2) the
    still unmatched tracks to the detections with ``confirm_score`` ≤ score < ``birth_score``
    (ByteTrack's second round). A matched track takes its detection's box as its next
    reference and is reported while the detection's score ≥ ``report_score``; an unmatched
    track is not reported and dies at ``miss_tolerance`` misses (remembered for
    ``revive_frames``); an unmatched confident detection not overlapping a matched track by
    IoU > ``birth_iou`` is a birth, which takes a remembered lost id back where the revival
    network says so."""

    rule: ClassVar[str] = "detections"

    confirm_score: float = 0.3
    """Lowest detection score of the second matching round."""
    confirm_iou: float = 0.3
    """Lowest IoU blend at which a track and a detection match."""
    seen_weight: float = 0.0
    """The IoU that matches a track to a detection is ``(1 - w) IoU(track query's predicted
    box) + w IoU(track's last matched box)``, the last matched box moved with the camera motion
    and the track's velocity (a track query's own box can slide onto a neighbour). 0: the
    predicted box only."""
    velocity_gain: float = 0.0
    """On every frame a track is matched, its image velocity (box centre per frame, after the
    camera-motion compensation) moves by this fraction towards the displacement of its last
    matched box per frame since (an exponential average); births start at rest, a revived track
    keeps its lost velocity. The last matched box the matching (``seen_weight``) and the
    revival features read is moved on by it for the frames since. 0: no velocity."""
    match_appearance: float = 0.0
    """With an appearance head: the IoU blend that assigns tracks to detections is lowered by
    this weight times the cosine distance of the track's running embedding and the detection's
    (BoT-SORT's fusion of motion and appearance, here additive); unknown embeddings cost
    nothing. 0: IoU only."""
    match_appearance_gate: float = 2.0
    """A track and a detection whose embeddings lie farther apart than this cosine distance
    (0–2) are never matched (DeepSORT's appearance gate); 2: off."""
    embedding_momentum: float = 0.9
    """With an appearance head: a track's embedding is ``normalize(m · old + (1 − m) · new)``
    on every frame it is matched (BoT-SORT's 0.9); a birth starts from its own, a revived track
    from its lost one's."""
    report_score: float = 0.0
    """A matched track is reported only while its detection's score ≥ this (a track matched
    in the second round by a weak detection stays alive, unreported)."""
    report_size_momentum: float = 0.0
    """The width and height of a reported box are its id's running mean in log space,
    ``m · old + (1 − m) · new`` per reported frame (the centre is the frame's own): a small
    person's single-frame box size is noisy. An id not reported for more than
    ``revive_frames`` frames (at least 1) starts again from its box. Only what is reported
    changes; matching reads the raw boxes. 0: the frame's own size."""
    camera_motion: bool = False
    """Before decoding a frame, move the track queries' reference boxes, the last matched boxes
    and the remembered lost tracks' boxes by the camera motion estimated from the previous
    frame (sparse optical flow + RANSAC similarity, BoT-SORT's CMC; :mod:`~.camera_motion`)."""
    shared_detections: bool = False
    """Decode the track queries beside the track-free pass's detection queries (blind to the
    tracks) instead of beside their own copy, one detection set fewer per frame
    (:meth:`~.model.JitTrackModel.decode_frame_checked`). The reported detections are
    unchanged."""
    crop_batch_stats: bool = False
    """With an appearance head that reads box crops: its crop CNN's batch norms normalise by
    the statistics of this frame's candidate crops instead of the running statistics of the
    fit (nothing stored changes)."""
    revive_frames: int = 0
    """Remember a dead track (id, last matched box, velocity, colours, embedding) for this
    many frames, its box moved with the camera motion; a birth may take its id back (the
    lost-track buffer of tracking-by-detection; MOTR has none). 0: no memory."""
    revive_feature_names: tuple[str, ...] = REVIVAL_FEATURES
    """The features (of :data:`REVIVAL_FEATURE_CATALOGUE`, in order, the last ``bias``) the
    revival network reads."""
    revive_hidden: int = 16
    """Tanh units of the revival network."""
    revive_weights: tuple[float, ...] = ()
    """The revival network ``s = w₂ · tanh(W₁ (f − μ) / σ + b₁) + b₂`` over a (birth, lost
    track) pair's features f (``revive_feature_names``): μ, σ (F each), W₁ (H × F, row-major),
    b₁ (H), w₂ (H) and b₂ (:func:`score_weight_count`), fitted on a validation split by
    ``jitgym track fit-association``. Births and lost tracks are matched one to one
    maximising ``s`` (Hungarian), the pairs with ``s > revive_threshold`` revived. Empty: no
    id is revived (the memory is kept for observers)."""
    revive_threshold: float = 0.0
    """Log-odds above which the revival network revives an id."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_range("confirm_score", self.confirm_score, 0.0, 1.0)
        _check_range("confirm_iou", self.confirm_iou, 0.0, 1.0)
        _check_range("seen_weight", self.seen_weight, 0.0, 1.0)
        _check_range("velocity_gain", self.velocity_gain, 0.0, 1.0)
        _check_range("match_appearance", self.match_appearance, 0.0, 10.0)
        _check_range("match_appearance_gate", self.match_appearance_gate, 0.0, 2.0)
        _check_range("embedding_momentum", self.embedding_momentum, 0.0, 1.0)
        _check_range("report_score", self.report_score, 0.0, 1.0)
        _check_range("report_size_momentum", self.report_size_momentum, 0.0, 0.99)
        for name in ("camera_motion", "shared_detections", "crop_batch_stats"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}={getattr(self, name)!r} must be a bool")
        _check_int("revive_frames", self.revive_frames, 0, 10_000)
        _check_feature_names(self, "revive_feature_names", REVIVAL_FEATURE_CATALOGUE)
        _check_int("revive_hidden", self.revive_hidden, 1, 4096)
        _check_weights(self, "revive_weights", self.revive_feature_names, self.revive_hidden)
        _check_range("revive_threshold", self.revive_threshold, -50.0, 50.0)
        if self.revive_weights and self.revive_frames == 0:
            raise ValueError(
                "revive_weights needs revive_frames > 0 (the lost-track memory it scores)"
            )

    @property
    def reads_appearance(self) -> bool:
        """Whether the matching reads appearance embeddings (``match_appearance`` or a gate)."""
        return self.match_appearance > 0 or self.match_appearance_gate < 2


RUNTIME_CONFIGS: dict[str, type[RuntimeConfig]] = {
    MotrRuleConfig.rule: MotrRuleConfig,
    DetectionRuleConfig.rule: DetectionRuleConfig,
}


def runtime_field_names(rule: str | None = None) -> tuple[str, ...]:
    """The fields of rule ``rule``'s config (None: of either rule), in order."""
    classes = RUNTIME_CONFIGS.values() if rule is None else (RUNTIME_CONFIGS[rule],)
    names: dict[str, None] = {}
    for cls in classes:
        names.update((f.name, None) for f in dataclasses.fields(cls))
    return tuple(names)


def check_runtime_changes(changes: dict[str, Any], rule: str | None = None) -> dict[str, Any]:
    """``changes`` if every key is a field of rule ``rule``'s config (None: of either);
    ValueError naming the others."""
    if not isinstance(changes, dict):
        raise ValueError(f"runtime changes must be a dict of fields, got {changes!r}")
    known = runtime_field_names(rule)
    bad = sorted(set(changes) - set(known))
    if bad:
        which = "RuntimeConfig" if rule is None else RUNTIME_CONFIGS[rule].__name__
        raise ValueError(f"unknown {which} fields {bad}; accepted: {sorted(known)}")
    return changes


def replace_runtime(runtime: RuntimeConfig, **changes: Any) -> RuntimeConfig:
    """``runtime`` with ``changes`` (fields of its own rule; validated again)."""
    check_runtime_changes(changes, runtime.rule)
    return dataclasses.replace(runtime, **changes)


def runtime_from_dict(data: dict[str, Any]) -> RuntimeConfig:
    """The run time a checkpoint header stores: ``{"rule": ..., fields}``, or a dict without
    ``rule`` (:func:`runtime_from_stored_fields`)."""
    if not isinstance(data, dict):
        raise ValueError(f"runtime must be a dict of run-time fields, got {data!r}")
    if "rule" not in data:
        return runtime_from_stored_fields(data)
    rest = dict(data)
    rule = rest.pop("rule")
    if rule not in RUNTIME_CONFIGS:
        raise ValueError(f"runtime rule {rule!r} is not one of {list(RUNTIME_CONFIGS)}")
    return _sub_from_dict(RUNTIME_CONFIGS[rule], rest, "runtime")


_STORED_FIELDS: dict[str, Any] = {
    "birth_score": 0.7,
    "death_score": 0.5,
    "miss_tolerance": 5,
    "output_score": 0.7,
    "min_area_px": 16.0,
    "max_tracks": 64,
    "duplicate_iou": 0.7,
    "birth_iou": 0.5,
    "detection_check": False,
    "confirm_score": 0.3,
    "confirm_iou": 0.3,
    "snap_iou": 0.5,
    "camera_motion": False,
    "revive_frames": 0,
    "revive_iou": 0.1,
    "revive_distance": 0.0,
    "revive_colour": 0.0,
    "report_detections": False,
    "seen_weight": 0.0,
    "revive_weights": (),
    "revive_threshold": 0.0,
    "revive_hidden": 0,
    "match_weights": (),
    "match_threshold": 0.0,
    "revive_feature_names": REVIVAL_FEATURES,
    "match_feature_names": (),
    "velocity_gain": 0.0,
    "embedding_momentum": 0.9,
    "match_appearance": 0.0,
    "match_appearance_gate": 2.0,
    "report_score": 0.0,
    "revive_low_score": 1.0,
    "revive_low_threshold": 0.0,
    "coast_score": 1.0,
    "coast_frames": 5,
    "coast_report": False,
    "report_track_blend": 0.0,
    "report_centre_blend": 0.0,
    "report_size_momentum": 0.0,
    "shared_detections": False,
    "crop_batch_stats": False,
}
"""The fields of a run time stored without ``rule`` (one config for every mode, ``mode`` by
``report_detections`` / ``detection_check``) and the value a missing key stands for (the
option off)."""

_OPTIONS_WITHOUT_A_RULE: tuple[tuple[str, Any, str], ...] = (
    ("match_weights", (), "a learned frame-to-frame matching score"),
    ("revive_low_score", 1.0, "revival from detections below birth_score"),
    ("coast_score", 1.0, "tracks kept alive on their own score without a detection"),
    ("coast_report", False, "reporting tracks kept alive on their own score"),
    ("report_track_blend", 0.0, "reported boxes blended towards the track query's box"),
    ("report_centre_blend", 0.0, "reported centres blended towards the last matched box"),
)
"""Stored options no tracker run time has, with their off value and what they did."""


def runtime_from_stored_fields(stored: dict[str, Any]) -> RuntimeConfig:
    """The run time of a header that stores one config for every mode (:data:`_STORED_FIELDS`):
    ``report_detections`` on gives a :class:`DetectionRuleConfig`, off a
    :class:`MotrRuleConfig`, each with the stored values of its own fields. The other stored
    fields are dropped when they are off or have no effect on that rule; ValueError naming
    the field when one turns on an option neither rule has."""
    unknown = sorted(set(stored) - set(_STORED_FIELDS))
    if unknown:
        raise ValueError(f"unknown runtime keys {unknown}; accepted: {sorted(_STORED_FIELDS)}")
    old = {**_STORED_FIELDS, **{k: tuple(v) if isinstance(v, list) else v
                                for k, v in stored.items()}}  # fmt: skip

    def refuse(name: str, what: str) -> ValueError:
        return ValueError(
            f"stored runtime field {name}={old[name]!r} turns on {what}, which no tracker run "
            f"time has (the rules are {list(RUNTIME_CONFIGS)}); store it off to load this file"
        )

    for name, off, what in _OPTIONS_WITHOUT_A_RULE:
        if old[name] != off:
            raise refuse(name, what)
    if old["report_detections"]:
        if not old["detection_check"]:
            raise refuse("report_detections", "reported detections without the detection pass")
        if old["revive_frames"] and not old["revive_weights"]:
            raise refuse("revive_frames", "revival by hand gates (revive_iou, revive_distance)")
        if old["revive_weights"] and old["revive_hidden"] == 0:
            raise refuse("revive_weights", "a logistic revival score (revive_hidden=0)")
        cls: type[RuntimeConfig] = DetectionRuleConfig
        if not old["revive_weights"]:
            old["revive_hidden"] = DetectionRuleConfig.revive_hidden
    else:
        for name, what in (
            ("detection_check", "the detection check on MOTR's track-query rule"),
            ("camera_motion", "camera-motion compensation on MOTR's track-query rule"),
            ("revive_frames", "a lost-track memory on MOTR's track-query rule"),
        ):
            if old[name]:
                raise refuse(name, what)
        cls = MotrRuleConfig
    return cls(**{f.name: old[f.name] for f in dataclasses.fields(cls)})


@dataclass(frozen=True)
class TrackerConfig:
    """The whole JitTrack configuration: sizes, paper switches, losses, QIM and runtime."""

    model: ModelConfig = field(default_factory=ModelConfig)
    sqr: bool = False
    """Semantic query refinement: ``Q̃ = Q_sem (1 - λ W)``,
    ``Q_sem = SelfAttn(CrossAttn(Q_d, F))``."""
    sqr_dilution: float = 0.5
    """λ, the dilution strength (not given in the paper)."""
    mar: bool = False
    """Motion-aware query rectification ``P_t' = P_t + B_m``, ``B_m = MHA(Q_t, H_t)``."""
    mar_max_offset: float = 0.25
    """Bound on each motion-bias component, in normalised image units (tanh-scaled)."""
    denoising: DenoisingKind = "none"
    """Denoising queries in training: ``"none"``, ``"gaussian"`` (DTS) or ``"motion"`` (MIDT)."""
    dn: DenoisingConfig = field(default_factory=DenoisingConfig)
    drift_loss: bool = False
    """Weight the L1 and GIoU terms of each object by ``W_drift`` (see ``LossConfig``)."""
    loss: LossConfig = field(default_factory=LossConfig)
    qim: QIMConfig = field(default_factory=QIMConfig)
    runtime: RuntimeConfig = field(default_factory=MotrRuleConfig)
    """The tracker run time: :class:`MotrRuleConfig` (the default, what training evaluates)
    or :class:`DetectionRuleConfig`."""

    def __post_init__(self) -> None:
        if self.denoising not in DENOISING_KINDS:
            raise ValueError(
                f"denoising={self.denoising!r} is not one of {', '.join(DENOISING_KINDS)}"
            )
        for name in ("sqr", "mar", "drift_loss"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}={getattr(self, name)!r} must be a bool")
        _check_range("sqr_dilution", self.sqr_dilution, 0.0, 1.0)
        _check_range("mar_max_offset", self.mar_max_offset, 0.0, 1.0, closed=False)
        for name, cls in (
            ("model", ModelConfig),
            ("dn", DenoisingConfig),
            ("loss", LossConfig),
            ("qim", QIMConfig),
            ("runtime", RuntimeConfig),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name} must be a {cls.__name__}, got {getattr(self, name)!r}")

    # -- serialisation (checkpoint header) -------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict of primitives (tuples become lists), the checkpoint header form."""
        return {**_to_plain(dataclasses.asdict(self)), "runtime": self.runtime.to_dict()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrackerConfig:
        """Inverse of :meth:`to_dict`; raises ValueError naming unknown or bad keys."""
        if not isinstance(data, dict):
            raise ValueError(f"a TrackerConfig dict is expected, got {type(data).__name__}")
        sub = {
            "model": ModelConfig,
            "dn": DenoisingConfig,
            "loss": LossConfig,
            "qim": QIMConfig,
        }
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown TrackerConfig keys {unknown}; accepted: {sorted(known)}")
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key == "runtime":
                kwargs[key] = runtime_from_dict(value)
            elif key in sub:
                kwargs[key] = _sub_from_dict(sub[key], value, key)
            else:
                kwargs[key] = value
        return cls(**kwargs)

    def replace(self, **changes: Any) -> TrackerConfig:
        """A copy with top-level fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def _to_plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_plain(v) for v in value]
    return value


LEGACY_DEFAULTS: dict[str, dict[str, Any]] = {
    "ModelConfig": {"backbone_blocks": (1, 1, 1)},
    "LossConfig": {"free_det_weight": 0.0},
}
"""Fields added after checkpoints were shipped, with the value those checkpoints were trained
under: a stored config without the key gets this value, not the new default."""


def model_config_from_dict(data: dict[str, Any]) -> ModelConfig:
    """A :class:`ModelConfig` from a stored dict (checkpoint or detector header); keys added
    since the dict was written take their :data:`LEGACY_DEFAULTS` value."""
    return _sub_from_dict(ModelConfig, data, "model")


def _sub_from_dict(cls: type, data: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ValueError(f"{prefix} must be a dict of {cls.__name__} fields, got {data!r}")
    data = {**LEGACY_DEFAULTS.get(cls.__name__, {}), **data}
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown {prefix} keys {unknown}; accepted: {sorted(known)}")
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return cls(**kwargs)


# -- presets -----------------------------------------------------------------------------------
def motr_baseline(model: ModelConfig | None = None) -> TrackerConfig:
    """The MOTR baseline: every paper component off (shared CPU-convergence aids stay on)."""
    return TrackerConfig(model=model or ModelConfig())


def jittrack(model: ModelConfig | None = None) -> TrackerConfig:
    """Full JitTrack: SQR, MAR, motion-inspired denoising and the drift loss."""
    return TrackerConfig(
        model=model or ModelConfig(), sqr=True, mar=True, denoising="motion", drift_loss=True
    )


def ablation_rows(model: ModelConfig | None = None) -> dict[str, TrackerConfig]:
    """The paper's component ablation (Table 2), cumulative, plus the drift loss as a last row.

    The paper's table adds MIDT, then SQR, then MAR; it does not list the drift loss, so it is
    its own final row, which equals :func:`jittrack`.
    """
    base = motr_baseline(model)
    midt = base.replace(denoising="motion")
    sqr = midt.replace(sqr=True)
    mar = sqr.replace(mar=True)
    return {
        "baseline": base,
        "+MIDT": midt,
        "+MIDT+SQR": sqr,
        "+MIDT+SQR+MAR": mar,
        "JitTrack (+drift)": mar.replace(drift_loss=True),
    }


def denoising_rows(model: ModelConfig | None = None) -> dict[str, TrackerConfig]:
    """The paper's denoising comparison (Table 3): baseline, Gaussian DTS, motion MIDT."""
    base = motr_baseline(model)
    return {
        "baseline": base,
        "+DTS": base.replace(denoising="gaussian"),
        "+MIDT": base.replace(denoising="motion"),
    }


def drift_rows(model: ModelConfig | None = None) -> dict[str, TrackerConfig]:
    """Variants of JitTrack's drift loss (trainable by name like the ablation rows):
    ``jittrack-drift-mean1`` is full JitTrack with ``LossConfig.drift_mean_one``."""
    full = jittrack(model)
    return {
        "jittrack-drift-mean1": full.replace(
            loss=dataclasses.replace(full.loss, drift_mean_one=True)
        ),
    }


PRESETS = {"motr-baseline": motr_baseline, "jittrack": jittrack}
"""Named presets, the names the runtime loader and CLI use."""


def preset(name: str, model: ModelConfig | None = None) -> TrackerConfig:
    """Config of a named preset (``"jittrack"`` or ``"motr-baseline"``)."""
    try:
        factory = PRESETS[name]
    except KeyError:
        raise ValueError(
            f"unknown tracker preset {name!r}; choose one of {sorted(PRESETS)}"
        ) from None
    return factory(model)
