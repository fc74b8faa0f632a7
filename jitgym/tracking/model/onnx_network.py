"""The frozen network's per-frame passes on ONNX Runtime: the run time's fast path.

Per frame the run time calls the network twice: :meth:`~.model.JitTrackModel.encode` on the
image and :meth:`~.model.JitTrackModel.decode_frame_checked` with the live track queries; then
the appearance head on the candidates (crop CNN and MLP, :meth:`OnnxNetwork.embed`) and QIM on
the kept queries (:meth:`OnnxNetwork.propagate_pair`).
Eagerly, PyTorch dispatches about 3,000 small operators for the two (25 % of them views and
copies), and at this network's size (1.2 M parameters, 256×144 input) their fixed cost is much
of the frame. :class:`OnnxNetwork` exports both passes to ONNX graphs (torch's TorchScript-based
exporter, in memory) and runs them on ONNX Runtime, which fuses and plans them once; on this
2-core CPU both passes then take about 40 % less time (``docs/tracker.md``, Speed).

- **The same network.** The graphs trace the model's own code
  (:meth:`~.model.JitTrackModel.checked_decoding` returns the tensors
  :func:`~.model.checked_outputs` turns into the two outputs), so every switch (SQR, MAR,
  fine memory, heatmap queries, the shared detection set) is the torch path's. Outputs agree
  to float rounding (within about 3e-5; a test checks 1e-4 on the shipped files over several
  track counts).
- **Frozen weights.** The graphs hold a copy of the weights taken at export; a change to the
  module afterwards is not seen. Trackers that train or fit their network use the torch path.
- **Track counts.** The decoder, QIM and head graphs have the track (box) count as a free
  dimension; a frame with no tracks (MAR and SQR's dilution skipped) has a decoder graph of
  its own. Each variant is exported on first use (about 1 s each), the encoder at
  construction (about 1.5 s); exports are kept for the life of the process, keyed by the
  weights, so a second tracker on the same file starts at once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
import warnings
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from .appearance import CROP_HEIGHT, CROP_WIDTH, check_crops
from .heatmap import HeatmapOutput
from .model import (
    CheckedDecoding,
    EncodedFrames,
    FrameOutput,
    JitTrackModel,
    TrackQueries,
    checked_outputs,
)

OPSET = 17
"""ONNX opset of the exported graphs."""

_EXPORTS: dict[tuple[str, str], tuple[bytes, tuple[str, ...]]] = {}
"""Exported graphs of this process: (weights key, graph name) → (ONNX bytes, output names)."""

_DECODING_FIELDS = tuple(f.name for f in dataclasses.fields(CheckedDecoding))


def onnx_available() -> bool:
    """Whether ``onnx`` (the exporter's dependency) and ``onnxruntime`` import."""
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


BACKENDS = ("torch", "onnx", "auto")
"""Accepted ``backend`` values of the tracker (see :func:`resolve_backend`)."""

BACKEND_ENV = "JITGYM_TRACKER_BACKEND"
"""Environment variable that ``auto`` reads first (``torch`` or ``onnx``): how to pick the
backend of trackers built deep inside other code, e.g. the env's perception."""


def resolve_backend(backend: str) -> str:
    """``torch`` or ``onnx`` for ``backend`` (one of :data:`BACKENDS`). ``auto``: the value of
    :data:`BACKEND_ENV` when set, else ``onnx`` when ``onnx`` and ``onnxruntime`` import.

    Raises:
        ValueError: an unknown backend (also in :data:`BACKEND_ENV`).
        ImportError: ``onnx`` asked for and not installed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r} is not one of {BACKENDS}")
    if backend == "auto" and os.environ.get(BACKEND_ENV):
        chosen = os.environ[BACKEND_ENV]
        if chosen not in ("torch", "onnx"):
            raise ValueError(f"{BACKEND_ENV}={chosen!r} is not one of ('torch', 'onnx')")
        backend = chosen
    if backend == "auto":
        return "onnx" if onnx_available() else "torch"
    if backend == "onnx" and not onnx_available():
        raise ImportError(_MISSING)
    return backend


_MISSING = (
    "the onnx backend needs the onnx and onnxruntime packages (pip install onnx onnxruntime); "
    "backend='torch' runs without them"
)


def weights_key(model: nn.Module) -> str:
    """SHA-1 of the model's config, parameters and buffers (what the graphs bake in)."""
    digest = hashlib.sha1(repr(getattr(model, "config", None)).encode())
    for name, tensor in (*model.named_parameters(), *model.named_buffers()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


class _EncodeGraph(nn.Module):
    """``encode`` of one image → memory and the heatmap's four maps."""

    def __init__(self, model: JitTrackModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, images: Tensor) -> tuple[Tensor, ...]:
        enc = self.model.encode(images)
        h = enc.heatmap
        return enc.memory, h.logits, h.log_size, h.offset, h.features


class _DecodeGraph(nn.Module):
    """The checked decoding of one frame → the non-None fields of its :class:`CheckedDecoding`
    (which ones: ``present``, set by the tracing call)."""

    def __init__(self, model: JitTrackModel, shared: bool, with_tracks: bool) -> None:
        super().__init__()
        self.model = model
        self.shared = shared
        self.with_tracks = with_tracks
        self.present: tuple[str, ...] = ()

    def forward(
        self,
        memory: Tensor,
        memory_pos: Tensor,
        logits: Tensor,
        log_size: Tensor,
        offset: Tensor,
        *tracks: Tensor,
    ) -> tuple[Tensor, ...]:
        # The decoding reads the heatmap's logits, sizes and offsets, not its features.
        heat = HeatmapOutput(logits, log_size, offset, logits)
        if self.with_tracks:
            queries = TrackQueries(tracks[0], tracks[1])
        else:
            queries = TrackQueries.empty(self.model.d_model, memory.device, memory.dtype)
        decoded = self.model.checked_decoding(memory, memory_pos, heat, queries, self.shared)
        values = {name: getattr(decoded, name) for name in _DECODING_FIELDS}
        self.present = tuple(name for name, value in values.items() if value is not None)
        return tuple(values[name] for name in self.present)


class _CropGraph(nn.Module):
    """The appearance head's crop CNN on uint8 crops (N, H, W, 3) → features (N, F)."""

    def __init__(self, model: JitTrackModel, batch_stats: bool) -> None:
        super().__init__()
        self.crop = model.appearance.crop
        self.batch_stats = batch_stats

    def forward(self, crops: Tensor) -> Tensor:
        return self.crop(crops, self.batch_stats)


class _QueryGraph(nn.Module):
    """QIM on the kept queries' decoder states and contents (1, K, d) → next contents."""

    def __init__(self, model: JitTrackModel) -> None:
        super().__init__()
        self.qim = model.qim

    def forward(self, hidden: Tensor, content: Tensor) -> Tensor:
        return self.qim(hidden, content)


class _EmbedGraph(nn.Module):
    """The appearance head on decoder states (N, d), colours (N, 6; NaN: unknown) and, when it
    reads them, uint8 box crops (N, H, W, 3) → unit embeddings (N, E)."""

    def __init__(self, model: JitTrackModel, batch_stats: bool) -> None:
        super().__init__()
        self.head = model.appearance
        self.batch_stats = batch_stats

    def forward(self, hidden: Tensor, colours: Tensor, *crops: Tensor) -> Tensor:
        return self.head(hidden, colours, crops[0] if crops else None, self.batch_stats)


def _export(module: nn.Module, args: tuple[Tensor, ...], names: list[str], dynamic: dict) -> bytes:
    """ONNX bytes of ``module`` (in eval mode: the exporter restores the mode it finds, on
    the wrapped model too, and the run time's torch parts need eval mode)."""
    module.eval()
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # The tracer warns about the shape checks it folds (fixed image size, track count ≥ 1)
        # and the exporter about its own deprecation; neither changes the graph.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            args,
            buffer,
            dynamo=False,
            opset_version=OPSET,
            input_names=names,
            dynamic_axes=dynamic,
            do_constant_folding=True,
        )
    return buffer.getvalue()


def _array(tensor: Tensor, dtype: type) -> np.ndarray:
    """A session input: ``tensor`` as a C-contiguous numpy array of ``dtype``."""
    return np.ascontiguousarray(tensor.detach().cpu().numpy(), dtype=dtype)


def _session_options(threads: int, spin: bool) -> Any:
    """Sequential execution on ``threads`` intra-op threads, all graph optimisations; pool
    threads spin during a run only with ``spin``, and never after it returns."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
    options.add_session_config_entry("session.force_spinning_stop", "1")
    return options


class OnnxNetwork:
    """``encode``, ``decode_frame_checked``, the appearance head (:meth:`embed`; its crop CNN
    alone: :meth:`crop_features`) and QIM (:meth:`propagate_pair`) of a frozen ``model`` on
    ONNX Runtime.

    threads: the CPU threads of a step. The encoder graph runs on one fewer (at least one):
    the tracker estimates the camera motion beside it on another. The decoder graphs run on
    all of them, their pool threads spinning during a run and stopped when it returns, so
    that they leave the cores to what runs next (the rest of the step in torch, the next
    frame's camera motion). Measured on 2 cores, in one process on a validation sequence,
    against all graphs on one thread: 24.2–27.3 ms per step against 26.2–31.2 ms; pool
    threads left to spin after a run made steps about twice as long (``docs/tracker.md``,
    Speed). The outputs are torch tensors (views of the sessions' arrays), like the model's.

    Raises:
        ImportError: ``onnx`` or ``onnxruntime`` is not installed (``pip install onnx
            onnxruntime``, both in the package's requirements).
        ValueError: ``threads`` < 1.
    """

    def __init__(self, model: JitTrackModel, threads: int = 2) -> None:
        if not onnx_available():
            raise ImportError(_MISSING)
        if threads < 1:
            raise ValueError(f"threads={threads} must be ≥ 1")
        self.model = model.eval()
        self.threads = threads
        self._key = weights_key(model)
        self._options = {
            "encode": _session_options(max(1, threads - 1), spin=False),
            "decode": _session_options(threads, spin=threads > 1),
        }
        self._sessions: dict[str, tuple[Any, tuple[str, ...]]] = {}
        m = model.config.model
        self._image_shape = (1, 3, m.image_height, m.image_width)
        with torch.inference_mode(False), torch.no_grad():
            # Weights only (sine embedding + level embedding): the same for every frame.
            self._memory_pos = model.encode(torch.zeros(self._image_shape)).memory_pos.clone()
        self._session("encode")

    # -- graphs ----------------------------------------------------------------------------
    def _session(self, name: str) -> tuple[Any, tuple[str, ...]]:
        """The session of graph ``name`` (``encode``, ``decode-{checked|shared}-{tracks|
        empty}`` or ``crop-{fitted|batch}``), exported on first use."""
        if name in self._sessions:
            return self._sessions[name]
        key = (self._key, name)
        if key not in _EXPORTS:
            _EXPORTS[key] = self._export(name)
        import onnxruntime as ort

        data, outputs = _EXPORTS[key]
        options = self._options["encode" if name.startswith("encode") else "decode"]
        session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        self._sessions[name] = (session, outputs)
        return self._sessions[name]

    def _export(self, name: str) -> tuple[bytes, tuple[str, ...]]:
        model = self.model
        with torch.inference_mode(False), torch.no_grad():
            image = torch.rand(self._image_shape, generator=torch.Generator().manual_seed(0))
            if name in ("encode", "encode-batch"):
                outputs = ("memory", "logits", "log_size", "offset", "features")
                dynamic = {"images": {0: "frames"}} if name == "encode-batch" else {}
                return _export(_EncodeGraph(model), (image,), ["images"], dynamic), outputs
            if name == "qim":
                d = model.d_model
                states = torch.randn(2, 1, 3, d, generator=torch.Generator().manual_seed(2))
                dynamic = {"hidden": {1: "tracks"}, "content": {1: "tracks"}}
                graph = _QueryGraph(model)
                return _export(graph, tuple(states), ["hidden", "content"], dynamic), ("content",)
            if name.startswith("embed-"):
                head = model.appearance
                hidden = torch.randn(3, model.d_model, generator=torch.Generator().manual_seed(3))
                colours = torch.rand(3, 6, generator=torch.Generator().manual_seed(4))
                colours[0, :3] = float("nan")  # traced through nan_to_num
                args: tuple[Tensor, ...] = (hidden, colours)
                names = ["hidden", "colours"]
                if head.reads_crops:
                    crops = torch.randint(0, 256, (3, CROP_HEIGHT, CROP_WIDTH, 3))
                    args += (crops.to(torch.uint8),)
                    names.append("crops")
                graph = _EmbedGraph(model, batch_stats=name == "embed-batch")
                dynamic = {n: {0: "boxes"} for n in names}
                return _export(graph, args, names, dynamic), ("embedding",)
            if name.startswith("crop-"):
                crops = torch.randint(0, 256, (3, CROP_HEIGHT, CROP_WIDTH, 3), dtype=torch.uint8)
                graph = _CropGraph(model, batch_stats=name == "crop-batch")
                dynamic = {"crops": {0: "boxes"}}
                return _export(graph, (crops,), ["crops"], dynamic), ("features",)
            _, kind, tracks = name.split("-")
            enc = model.encode(image)
            h = enc.heatmap
            args: tuple[Tensor, ...] = (
                enc.memory,
                self._memory_pos,
                h.logits,
                h.log_size,
                h.offset,
            )
            names = ["memory", "memory_pos", "logits", "log_size", "offset"]
            dynamic: dict = {}
            if tracks == "tracks":
                content = torch.randn(3, model.d_model, generator=torch.Generator().manual_seed(1))
                args += (content, torch.tensor([[0.3, 0.4, 0.05, 0.1]] * 3))
                names += ["track_content", "track_boxes"]
                dynamic = {"track_content": {0: "tracks"}, "track_boxes": {0: "tracks"}}
            graph = _DecodeGraph(model, shared=kind == "shared", with_tracks=tracks == "tracks")
            graph(*args)  # sets graph.present
            return _export(graph, args, names, dynamic), graph.present

    # -- the two passes --------------------------------------------------------------------
    def encode(self, images: Tensor) -> EncodedFrames:
        """:meth:`JitTrackModel.encode` of one image (1, 3, H, W) at the model size."""
        if tuple(images.shape) != self._image_shape:
            raise ValueError(f"images must be {self._image_shape}, got {tuple(images.shape)}")
        session, _ = self._session("encode")
        feed = {"images": _array(images, np.float32)}
        memory, logits, log_size, offset, features = (
            torch.from_numpy(a) for a in session.run(None, feed)
        )
        heat = HeatmapOutput(logits, log_size, offset, features)
        return EncodedFrames(memory, self._memory_pos, self.model.token_xy, heat)

    def encode_batch(self, images: Tensor) -> EncodedFrames:
        """:meth:`JitTrackModel.encode` of T images (T, 3, H, W) at the model size in one run
        of a graph with a dynamic frame axis (``encode-batch``, exported on first use beside
        the one-image graph, which :meth:`encode` keeps running)."""
        if images.dim() != 4 or tuple(images.shape[1:]) != self._image_shape[1:]:
            raise ValueError(
                f"images must be (T, *{self._image_shape[1:]}), got {tuple(images.shape)}"
            )
        session, _ = self._session("encode-batch")
        feed = {"images": _array(images, np.float32)}
        memory, logits, log_size, offset, features = (
            torch.from_numpy(a) for a in session.run(None, feed)
        )
        heat = HeatmapOutput(logits, log_size, offset, features)
        return EncodedFrames(memory, self._memory_pos, self.model.token_xy, heat)

    def decode_frame_checked(
        self,
        enc: EncodedFrames,
        t: int,
        tracks: TrackQueries | None = None,
        shared_detections: bool = False,
    ) -> tuple[FrameOutput, FrameOutput]:
        """:meth:`JitTrackModel.decode_frame_checked` of frame ``t`` of ``enc``."""
        heat = enc.heatmap.frame(t)
        with_tracks = tracks is not None and tracks.num > 0
        name = f"decode-{'shared' if shared_detections else 'checked'}-"
        session, outputs = self._session(name + ("tracks" if with_tracks else "empty"))
        arrays = {
            "memory": enc.memory[t : t + 1],
            "memory_pos": enc.memory_pos,
            "logits": heat.logits,
            "log_size": heat.log_size,
            "offset": heat.offset,
        }
        if with_tracks:
            arrays["track_content"] = tracks.content
            arrays["track_boxes"] = tracks.boxes
        feed = {k: _array(v, np.float32) for k, v in arrays.items()}
        values = dict(zip(outputs, session.run(None, feed), strict=True))
        decoded = CheckedDecoding(
            **{f: torch.from_numpy(values[f]) if f in values else None for f in _DECODING_FIELDS}
        )
        return checked_outputs(decoded, heat, shared_detections)

    def query_interaction(self, hidden: Tensor, content: Tensor) -> Tensor:
        """``model.qim(hidden, content)`` of the kept queries (1, K, d) (K = 0: ``content``)."""
        if hidden.shape[1] == 0:
            return content
        session, _ = self._session("qim")
        feed = {"hidden": _array(hidden, np.float32), "content": _array(content, np.float32)}
        return torch.from_numpy(session.run(None, feed)[0])

    def propagate_pair(
        self, out: FrameOutput, keep: Tensor, other: FrameOutput, keep_other: Tensor
    ) -> TrackQueries:
        """:meth:`JitTrackModel.propagate_pair` with QIM on ONNX Runtime."""
        return self.model.propagate_pair(out, keep, other, keep_other, self.query_interaction)

    def embed(
        self,
        hidden: Tensor,
        colours: Tensor,
        crops: Tensor | None = None,
        batch_stats: bool = False,
    ) -> Tensor:
        """The appearance head (:meth:`~.appearance.AppearanceHead.forward`) of decoder states
        ``hidden`` (N, d), box ``colours`` (N, 6; NaN: unknown) and, for a head that reads
        them, uint8 ``crops`` (N, H, W, 3), crop CNN and MLP in one graph.

        Raises:
            ValueError: the model has no appearance head; crops missing for a head that reads
                them, or shapes that do not fit.
        """
        head = self.model.appearance
        if head is None:
            raise ValueError("this model has no appearance head")
        head.check_inputs(hidden, colours, crops)
        feed = {"hidden": _array(hidden, np.float32), "colours": _array(colours, np.float32)}
        if head.reads_crops:
            check_crops(crops)
            feed["crops"] = _array(crops, np.uint8)
        session, _ = self._session("embed-batch" if batch_stats else "embed-fitted")
        return torch.from_numpy(session.run(None, feed)[0])

    def crop_features(self, crops: Tensor, batch_stats: bool = False) -> Tensor:
        """The appearance head's crop CNN on uint8 ``crops`` (N, H, W, 3) (:func:`~.appearance.
        box_crops`): :meth:`~.appearance.CropEncoder.forward` with ``batch_stats``.

        Raises:
            ValueError: the model's head reads no crops, or ``crops`` has the wrong shape.
        """
        head = self.model.appearance
        if head is None or not head.reads_crops:
            raise ValueError("this model's appearance head reads no box crops")
        check_crops(crops)
        session, _ = self._session("crop-batch" if batch_stats else "crop-fitted")
        feed = {"crops": _array(crops, np.uint8)}
        return torch.from_numpy(session.run(None, feed)[0])
