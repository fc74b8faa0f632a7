"""The JitTrack network: MOTR-style end-to-end tracker with optional SQR, MAR and denoising.

Per frame (batch 1; a clip is a sequence of frames):

1. :meth:`JitTrackModel.encode` — CNN backbone (stride 4, 8 and 16), transformer encoder over
   the stride-16 tokens with sine position embeddings, centre heatmap at stride 4 on the fused
   stride-4 / stride-8 / upsampled encoder features. The decoder memory is the encoder tokens
   followed by the projected stride-8 features. Frames do not interact here, so a whole clip is
   encoded in one batch.
2. :meth:`JitTrackModel.decode_frame` — detection queries (learned content, reference boxes from
   the heatmap's top-K peaks), optionally refined by SQR; track queries from the previous frame,
   optionally rectified by MAR; optional denoising queries in front. One decoder pass over
   ``[dn, det, track]`` with the denoising attention mask; denoising outputs are split off.
3. :meth:`JitTrackModel.propagate` — QIM update of the queries chosen to be next frame's tracks.

Query order in every output is ``[detection (num_det), track (M)]``. Boxes are normalised
``(cx, cy, w, h)`` in [0, 1] of the model input image.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .appearance import AppearanceHead
from .backbone import Backbone, Encoder
from .config import BACKBONE_PRECISIONS, ModelConfig, TrackerConfig
from .decoder import Decoder
from .denoising import DenoisingQueries, build_attention_mask
from .heatmap import CenterHead, HeatmapOutput, topk_boxes
from .layers import MemoryKV, blocked_to_bias, grid_centers, sine_embed
from .mar import MotionRectifier, pool_heat_to_tokens
from .qim import QueryInteraction
from .sqr import SemanticQueryRefinement


@dataclass
class EncodedFrames:
    """Encoder output of T frames.

    memory (T, S, d) decoder memory: the encoder's stride-16 tokens (H/16 · W/16, row-major),
    followed with ``fine_memory`` by the projected stride-8 heatmap features (H/8 · W/8);
    memory_pos (1, S, d) their sine embedding plus a per-level embedding; token_xy (S, 2)
    normalised token centres; heatmap the dense predictions (batch T).
    """

    memory: Tensor
    memory_pos: Tensor
    token_xy: Tensor
    heatmap: HeatmapOutput

    @property
    def num_frames(self) -> int:
        return self.memory.shape[0]


@dataclass
class TrackQueries:
    """Track queries carried to the next frame.

    content (M, d) query content (keeps its autograd graph across frames in training);
    boxes (M, 4) reference boxes, normalised cxcywh, detached.
    """

    content: Tensor
    boxes: Tensor

    @property
    def num(self) -> int:
        return self.content.shape[0]

    @staticmethod
    def empty(
        d_model: int, device: torch.device, dtype: torch.dtype = torch.float32
    ) -> TrackQueries:
        return TrackQueries(
            torch.zeros(0, d_model, device=device, dtype=dtype),
            torch.zeros(0, 4, device=device, dtype=dtype),
        )


@dataclass
class FrameOutput:
    """Decoder output of one frame (denoising queries split off).

    logits (L, Q) class logits and boxes (L, Q, 4) normalised cxcywh per decoder layer, over
    Q = num_det + M queries ordered ``[det, track]``; hidden (Q, d) last-layer states;
    query_content (Q, d) the decoder's input content (QIM residual); det_ref (num_det, 4) the
    detection reference boxes; dn_boxes (L, K, 4) denoising predictions or None; motion_bias
    (M, 2) MAR's B_m or None; dilution (num_det,) SQR's W_dil or None; heatmap the frame's
    dense predictions (batch 1).
    """

    logits: Tensor
    boxes: Tensor
    hidden: Tensor
    query_content: Tensor
    num_det: int
    det_ref: Tensor
    dn_boxes: Tensor | None
    motion_bias: Tensor | None
    dilution: Tensor | None
    heatmap: HeatmapOutput

    @property
    def num_tracks(self) -> int:
        return self.logits.shape[1] - self.num_det


@dataclass
class _Frame:
    """Inputs shared by the decodings of one frame (see :meth:`JitTrackModel._frame_inputs`)."""

    n_det: int
    det_ref: Tensor  # (1, n_det, 4)
    det_content: Tensor  # (1, n_det, d) learned content
    q_sem: Tensor | None  # (1, n_det, d) SQR's Q_sem, or None without SQR
    track_content: Tensor  # (1, M, d)
    track_ref: Tensor  # (1, M, 4), rectified by MAR when on
    heat_tokens: Tensor  # (1, S)
    kv: MemoryKV
    motion_bias: Tensor | None  # (M, 2)
    heat: HeatmapOutput

    @property
    def num_tracks(self) -> int:
        return self.track_content.shape[1]


@dataclass
class CheckedDecoding:
    """The tensors of one checked decoding (:meth:`JitTrackModel.checked_decoding`): logits
    (L, 1, Q), boxes (L, 1, Q, 4), hidden (1, Q, d) and input content (1, Q, d) over the query
    rows ``[det, track, det']`` (``[det', track]`` with ``shared_detections``), the detection
    references (1, n_det, 4), MAR's bias (M, 2) or None and SQR's dilution (n_det,) or None.

    Tensors only, so that an exported graph (:mod:`.onnx_network`) returns the same record.
    """

    logits: Tensor
    boxes: Tensor
    hidden: Tensor
    content: Tensor
    det_ref: Tensor
    motion_bias: Tensor | None
    dilution: Tensor | None


def _rows_output(
    decoded: CheckedDecoding,
    rows: slice,
    heat: HeatmapOutput,
    motion_bias: Tensor | None,
    dilution: Tensor | None,
) -> FrameOutput:
    """The :class:`FrameOutput` of query rows ``rows`` of one decoder call."""
    return FrameOutput(
        logits=decoded.logits[:, 0, rows],
        boxes=decoded.boxes[:, 0, rows],
        hidden=decoded.hidden[0, rows],
        query_content=decoded.content[0, rows],
        num_det=decoded.det_ref.shape[1],
        det_ref=decoded.det_ref[0],
        dn_boxes=None,
        motion_bias=motion_bias,
        dilution=dilution,
        heatmap=heat,
    )


def checked_outputs(
    decoded: CheckedDecoding, heat: HeatmapOutput, shared_detections: bool = False
) -> tuple[FrameOutput, FrameOutput]:
    """The pair :meth:`JitTrackModel.decode_frame_checked` returns, from its tensors: the
    frame decoded with the track queries and without them (``heat``: the frame's heatmap)."""
    n_det = decoded.det_ref.shape[1]
    if shared_detections:
        zeros = decoded.dilution
        return (
            _rows_output(decoded, slice(None), heat, decoded.motion_bias, zeros),
            _rows_output(decoded, slice(0, n_det), heat, None, zeros),
        )
    split = decoded.content.shape[1] - n_det  # n_det + M: where the track-free copy starts
    free_w = None if decoded.dilution is None else torch.zeros_like(decoded.dilution)
    return (
        _rows_output(decoded, slice(0, split), heat, decoded.motion_bias, decoded.dilution),
        _rows_output(decoded, slice(split, None), heat, None, free_w),
    )


def resize_to_input(images: Tensor, m: ModelConfig) -> Tensor:
    """Images (N, 3, h, w) at the model's input size (N, 3, image_height, image_width):
    bilinear with antialiasing, as training and the run time both resize; unchanged where
    they are that size already."""
    if images.shape[-2:] == (m.image_height, m.image_width):
        return images
    return F.interpolate(
        images,
        size=(m.image_height, m.image_width),
        mode="bilinear",
        align_corners=False,
        antialias=True,
    )


def check_backbone_precision(value: object) -> torch.dtype | None:
    """The autocast dtype for ``value`` (None for float32); ValueError naming the accepted
    values for anything else."""
    if value not in BACKBONE_PRECISIONS:
        raise ValueError(
            f"backbone_precision must be one of {list(BACKBONE_PRECISIONS)}, got {value!r}"
        )
    return torch.bfloat16 if value == "bfloat16" else None


class JitTrackModel(nn.Module):
    """JitTrack / MOTR network; every paper component switched by ``config``."""

    def __init__(self, config: TrackerConfig) -> None:
        super().__init__()
        self.config = config
        m = config.model
        d = m.d_model
        self.d_model = d
        self.token_hw = (m.image_height // 16, m.image_width // 16)
        self.heat_hw = (m.image_height // 8, m.image_width // 8)
        self.backbone = Backbone(m.backbone_channels, d, m.backbone_blocks)
        self.backbone_autocast: torch.dtype | None = None
        """A training setting, not stored: when a dtype (``torch.bfloat16``), :meth:`encode`
        runs the CNN backbone under ``torch.autocast`` in it and hands float32 features on
        (mixed precision: the weights, the encoder, the heads and the losses stay float32).
        None (the default, and what the run time uses) runs it in float32."""
        self.encoder = Encoder(m.enc_layers, d, m.num_heads, m.ffn_dim, m.dropout)
        heat_dim = max(d // 2, 16)
        self.center_head = CenterHead(
            m.backbone_channels[1], m.backbone_channels[2], d, heat_dim, m.heatmap_stride
        )
        self.fine_proj = nn.Linear(heat_dim, d) if m.fine_memory else None
        self.level_embed = nn.Parameter(torch.randn(2 if m.fine_memory else 1, d) * 0.02)
        finest_hw = self.heat_hw if m.fine_memory else self.token_hw
        cell_wh = (1.0 / finest_hw[1], 1.0 / finest_hw[0])  # spatial-prior σ floor
        self.decoder = Decoder(
            m.dec_layers,
            d,
            m.num_heads,
            m.ffn_dim,
            m.dropout,
            cell_wh,
            [self.token_hw, self.heat_hw] if m.fine_memory else [self.token_hw],
            m.spatial_prior,
            m.heatmap_attention,
        )
        self.det_content = nn.Embedding(m.num_det_queries, d)
        if m.heatmap_query_init:
            self.det_ref = None
        else:
            self.det_ref = nn.Embedding(m.num_det_queries, 4)
            nn.init.uniform_(self.det_ref.weight[:, :2], -2.0, 2.0)
            nn.init.constant_(self.det_ref.weight[:, 2:], -2.5)  # sigmoid(-2.5) ≈ 0.08: small
        self.dn_content = nn.Parameter(torch.zeros(d)) if config.denoising != "none" else None
        if self.dn_content is not None:
            nn.init.normal_(self.dn_content, std=0.02)
        self.sqr = (
            SemanticQueryRefinement(d, m.num_heads, config.sqr_dilution, m.dropout)
            if config.sqr
            else None
        )
        self.mar = (
            MotionRectifier(d, m.num_heads, config.mar_max_offset, m.dropout)
            if config.mar
            else None
        )
        self.qim = QueryInteraction(d, m.num_heads, m.ffn_dim, m.dropout)
        self.appearance = (
            AppearanceHead(d, m.appearance_dim, crop=m.appearance_crop)
            if m.appearance_dim
            else None
        )
        token_xy = grid_centers(self.token_hw[1], self.token_hw[0])
        self.num_coarse_tokens = token_xy.shape[0]
        if m.fine_memory:
            token_xy = torch.cat((token_xy, grid_centers(self.heat_hw[1], self.heat_hw[0])))
        self.register_buffer("token_xy", token_xy, persistent=False)
        self.register_buffer("token_pos", sine_embed(token_xy, d // 2)[None], persistent=False)

    # -- 1. encoder ------------------------------------------------------------------------
    def encode(self, images: Tensor) -> EncodedFrames:
        """images (T, 3, H, W) RGB in [0, 1] at the model size → :class:`EncodedFrames`."""
        m = self.config.model
        if images.dim() != 4 or images.shape[1:] != (3, m.image_height, m.image_width):
            raise ValueError(
                f"images must be (T, 3, {m.image_height}, {m.image_width}), got "
                f"{tuple(images.shape)}"
            )
        if self.backbone_autocast is None:
            f4, f8, f16 = self.backbone(images)
        else:
            with torch.autocast(images.device.type, dtype=self.backbone_autocast):
                features = self.backbone(images)
            f4, f8, f16 = (f.float() for f in features)
        tokens = f16.flatten(2).transpose(1, 2)  # (T, S16, d), row-major
        n16 = self.num_coarse_tokens
        pos16 = self.token_pos[:, :n16] + self.level_embed[0]
        memory = self.encoder(tokens, pos16)
        enc_map = memory.transpose(1, 2).reshape(f16.shape)
        heat = self.center_head(f4, f8, enc_map)
        memory_pos = pos16
        if self.fine_proj is not None:
            fine = self.fine_proj(heat.features.flatten(2).transpose(1, 2))  # (T, S8, d)
            memory = torch.cat((memory, fine), dim=1)
            memory_pos = torch.cat((pos16, self.token_pos[:, n16:] + self.level_embed[1]), dim=1)
        return EncodedFrames(memory, memory_pos, self.token_xy, heat)

    def heat_tokens(self, heat: HeatmapOutput) -> Tensor:
        """Centre probability of every memory token (B, S): max-pooled onto the stride-16
        tokens and onto the stride-8 tokens."""
        coarse = pool_heat_to_tokens(heat.logits, self.token_hw)
        if self.fine_proj is None:
            return coarse
        return torch.cat((coarse, pool_heat_to_tokens(heat.logits, self.heat_hw)), dim=1)

    # -- 2. decoder ------------------------------------------------------------------------
    def decode_frame(
        self,
        enc: EncodedFrames,
        t: int,
        tracks: TrackQueries | None = None,
        dn: DenoisingQueries | None = None,
    ) -> FrameOutput:
        """Decode frame ``t`` of ``enc`` with the given track and denoising queries."""
        frame = self._frame_inputs(enc, t, tracks)
        det_content, dilution = frame.det_content, None
        if self.sqr is not None:
            det_content, w = self.sqr.dilute(frame.q_sem, frame.track_content)
            dilution = w[0]
        contents = [det_content, frame.track_content]
        refs = [frame.det_ref, frame.track_ref]
        self_bias = None
        n_dn = 0
        if dn is not None:
            if self.dn_content is None:
                raise ValueError("denoising queries given but config.denoising is 'none'")
            n_dn = dn.num_queries
            contents.insert(0, self.dn_content.expand(1, n_dn, self.d_model))
            refs.insert(0, dn.boxes[None])
            blocked = build_attention_mask(
                dn.num_groups, dn.group_size, frame.n_det + frame.num_tracks, frame.kv.key.device
            )
            self_bias = blocked_to_bias(blocked, frame.kv.key.dtype)
        content = torch.cat(contents, dim=1)
        ref = torch.cat(refs, dim=1)
        logits, boxes, hidden = self.decoder(content, ref, frame.kv, self_bias, frame.heat_tokens)
        return FrameOutput(
            logits=logits[:, 0, n_dn:],
            boxes=boxes[:, 0, n_dn:],
            hidden=hidden[0, n_dn:],
            query_content=content[0, n_dn:],
            num_det=frame.n_det,
            det_ref=frame.det_ref[0],
            dn_boxes=boxes[:, 0, :n_dn] if dn is not None else None,
            motion_bias=frame.motion_bias,
            dilution=dilution,
            heatmap=frame.heat,
        )

    def decode_frame_checked(
        self,
        enc: EncodedFrames,
        t: int,
        tracks: TrackQueries | None = None,
        shared_detections: bool = False,
    ) -> tuple[FrameOutput, FrameOutput]:
        """``(decode_frame(enc, t, tracks), decode_frame(enc, t, None))`` in one decoder pass.

        The run time's detection check needs the frame decoded with the track queries and
        once without them. Here both share the memory projection, the heatmap peaks and SQR's
        track-independent part, and run as one query set ``[det, track, det']`` whose
        self-attention mask keeps ``det'`` (the track-free copy) and the rest from seeing each
        other, so each half equals its own pass (up to float rounding) at one pass's overhead.

        ``shared_detections``: decode ``[det', track]`` only, ``det'`` blind to the tracks
        and the tracks seeing ``det'`` (the first output's detection rows are then ``det'``'s):
        the track-free half is still exact, the track queries see detection queries that
        have not seen them (in training they had), and the decoder runs one detection set
        fewer. For a run time that reads detections from the track-free half only.
        """
        frame = self._frame_inputs(enc, t, tracks)
        decoded = self._checked(frame, shared_detections)
        return checked_outputs(decoded, frame.heat, shared_detections)

    def checked_decoding(
        self,
        memory: Tensor,
        memory_pos: Tensor,
        heat: HeatmapOutput,
        tracks: TrackQueries,
        shared_detections: bool = False,
    ) -> CheckedDecoding:
        """The tensors of :meth:`decode_frame_checked` for one frame, from tensors only: its
        memory (1, S, d), the memory's position embedding (1, S, d), its heatmap and the
        track queries. What :mod:`.onnx_network` exports; :func:`checked_outputs` turns the
        record into the pair of outputs."""
        enc = EncodedFrames(memory, memory_pos, self.token_xy, heat)
        return self._checked(self._frame_inputs(enc, 0, tracks), shared_detections)

    def _checked(self, frame: _Frame, shared_detections: bool) -> CheckedDecoding:
        """One decoder pass over ``[det, track, det']`` (``det'`` the track-free copy, which
        the mask keeps apart from the rest) or, with ``shared_detections``, over
        ``[det', track]`` with the detection rows blind to the tracks. Row indices come from
        the query count, so a traced graph keeps the track count free."""
        n_det = frame.n_det
        if shared_detections:
            free = frame.q_sem if self.sqr is not None else frame.det_content
            content = torch.cat((free, frame.track_content), dim=1)
            ref = torch.cat((frame.det_ref, frame.track_ref), dim=1)
            is_track = torch.arange(content.shape[1], device=content.device) >= n_det
            blocked = ~is_track[:, None] & is_track[None, :]  # detection rows, track columns
            dilution = None if self.sqr is None else free.new_zeros(n_det)
        else:
            det_content, free_content, dilution = frame.det_content, frame.det_content, None
            if self.sqr is not None:
                det_content, w = self.sqr.dilute(frame.q_sem, frame.track_content)
                free_content, dilution = frame.q_sem, w[0]  # W_dil = 0 without tracks
            content = torch.cat((det_content, frame.track_content, free_content), dim=1)
            ref = torch.cat((frame.det_ref, frame.track_ref, frame.det_ref), dim=1)
            rows = torch.arange(content.shape[1], device=content.device)
            group = rows >= content.shape[1] - n_det  # the track-free copy
            blocked = group[:, None] != group[None, :]
        self_bias = blocked_to_bias(blocked, content.dtype)
        logits, boxes, hidden = self.decoder(content, ref, frame.kv, self_bias, frame.heat_tokens)
        return CheckedDecoding(
            logits, boxes, hidden, content, frame.det_ref, frame.motion_bias, dilution
        )

    def _frame_inputs(self, enc: EncodedFrames, t: int, tracks: TrackQueries | None) -> _Frame:
        """What every decoding of frame ``t`` shares: memory projection, heatmap peaks as
        detection references, MAR-rectified track references, SQR's ``Q_sem``."""
        d = self.d_model
        memory = enc.memory[t : t + 1]
        heat = enc.heatmap.frame(t)
        if tracks is None:
            tracks = TrackQueries.empty(d, memory.device, memory.dtype)
        n_det = self.config.model.num_det_queries
        if self.det_ref is None:
            det_ref = topk_boxes(heat, n_det)[0].detach()  # (1, n_det, 4)
        else:
            det_ref = self.det_ref.weight.sigmoid()[None]
        det_content = self.det_content.weight[None]
        track_content = tracks.content[None]
        track_ref = tracks.boxes[None]
        heat_tokens = self.heat_tokens(heat).detach()  # the heatmap is trained by its own loss
        kv = self.decoder.project_memory(memory, enc.memory_pos, enc.token_xy)
        motion_bias = None
        if self.mar is not None and tracks.num > 0:
            track_ref, bias = self.mar(
                track_content, self.decoder.query_pos(track_ref), track_ref, kv, heat_tokens
            )
            motion_bias = bias[0]
        q_sem = None
        if self.sqr is not None:
            q_sem = self.sqr.refine(
                det_content,
                self.decoder.query_pos(det_ref),
                kv,
                self.decoder.cross_bias(det_ref, heat_tokens),
            )
        return _Frame(
            n_det, det_ref, det_content, q_sem, track_content, track_ref, heat_tokens, kv,
            motion_bias, heat,
        )  # fmt: skip

    def forward_frame(self, image: Tensor, tracks: TrackQueries | None = None) -> FrameOutput:
        """Encode and decode one image (3, H, W) in [0, 1] at the model size."""
        return self.decode_frame(self.encode(image[None]), 0, tracks)

    def forward(self, image: Tensor, tracks: TrackQueries | None = None) -> FrameOutput:
        """Same as :meth:`forward_frame` (training runs clips through ``forward_clip``)."""
        return self.forward_frame(image, tracks)

    # -- 3. propagation --------------------------------------------------------------------
    def propagate(self, out: FrameOutput, keep: Tensor) -> TrackQueries:
        """Next frame's track queries from queries ``keep`` (P,) (indices into ``[det, track]``):
        content from QIM, reference boxes = last-layer predicted boxes (detached)."""
        hidden = out.hidden[keep][None]
        content = out.query_content[keep][None]
        new_content = self.qim(hidden, content)[0]
        return TrackQueries(new_content, out.boxes[-1, keep].detach())

    def propagate_pair(
        self,
        out: FrameOutput,
        keep: Tensor,
        other: FrameOutput,
        keep_other: Tensor,
        interaction: Callable[[Tensor, Tensor], Tensor] | None = None,
    ) -> TrackQueries:
        """Like :meth:`propagate` over queries ``keep`` of ``out`` followed by ``keep_other``
        of ``other`` (a second decoding of the same frame), updated together by QIM
        (``interaction``: a stand-in for ``self.qim``, e.g. its ONNX Runtime graph)."""
        hidden = torch.cat((out.hidden[keep], other.hidden[keep_other]))[None]
        content = torch.cat((out.query_content[keep], other.query_content[keep_other]))[None]
        boxes = torch.cat((out.boxes[-1, keep], other.boxes[-1, keep_other]))
        qim = self.qim if interaction is None else interaction
        return TrackQueries(qim(hidden, content)[0], boxes.detach())
