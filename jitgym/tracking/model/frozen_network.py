"""The frozen network as the tracker run times call it: preprocessing, the per-frame passes
(on the torch module or its ONNX Runtime graphs, :mod:`.onnx_network`) and the camera-motion
estimate.

Both run times (:mod:`.runtime`) hold one :class:`FrozenNetwork`. It owns no tracker state
except the camera-motion estimator's previous frame (:meth:`FrozenNetwork.reset`).
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from torch import Tensor

from .appearance import box_crops
from .camera_motion import CameraMotion
from .model import EncodedFrames, FrameOutput, JitTrackModel, TrackQueries, resize_to_input
from .onnx_network import OnnxNetwork, resolve_backend


def check_rgb(rgb: np.ndarray) -> None:
    """ValueError unless ``rgb`` is a uint8 (H, W, 3) array."""
    if (
        not isinstance(rgb, np.ndarray)
        or rgb.dtype != np.uint8
        or rgb.ndim != 3
        or rgb.shape[2] != 3
    ):
        shape = getattr(rgb, "shape", None)
        dtype = getattr(rgb, "dtype", type(rgb).__name__)
        raise ValueError(f"rgb must be a uint8 (H, W, 3) array, got {dtype} {shape}")


class FrozenNetwork:
    """A :class:`JitTrackModel` in eval mode and how its passes run.

    backend: ``torch``, ``onnx`` or ``auto`` (:func:`~.onnx_network.resolve_backend`; ``auto``
    on a GPU model is ``torch``): with ``onnx`` the encoder, the checked decoding, QIM and the
    appearance head run as ONNX Runtime graphs of the weights at construction (CPU only; the
    same outputs to float rounding). threads: the graphs' CPU threads (None: torch's
    intra-op threads).
    """

    def __init__(
        self, model: JitTrackModel, backend: str = "torch", threads: int | None = None
    ) -> None:
        self.model = model.eval()
        self.device = next(model.parameters()).device
        self.backend = resolve_backend(backend)
        if self.backend == "onnx" and self.device.type != "cpu":
            if backend != "auto":
                raise ValueError(
                    f"backend='onnx' runs on the CPU; this model is on {self.device} "
                    "(use backend='torch' or move the model to the CPU)"
                )
            self.backend = "torch"
        if threads is not None and threads < 1:
            raise ValueError(f"threads={threads} must be ≥ 1 (or None: torch's threads)")
        self._passes: JitTrackModel | OnnxNetwork = model
        if self.backend == "onnx":
            self._passes = OnnxNetwork(model, threads or torch.get_num_threads())
        self.embedding_dim = (
            model.config.model.appearance_dim if model.appearance is not None else 0
        )
        """Size of the appearance embeddings (0: the model has no appearance head)."""
        self.overlap_camera_motion = True
        """Estimate the camera motion on a second thread while the frame is encoded (the two
        are independent; OpenCV and torch release the GIL). The outputs are the same either
        way. An instance's worker thread ends when the instance is collected."""
        self._camera_motion = CameraMotion()
        self._motion_worker: ThreadPoolExecutor | None = None

    @property
    def d_model(self) -> int:
        return self.model.d_model

    @property
    def reads_crops(self) -> bool:
        """Whether the appearance head reads box crops of the frame."""
        return self.model.appearance is not None and self.model.appearance.reads_crops

    def reset(self) -> None:
        """Forget the previous frame of the camera-motion estimate."""
        self._camera_motion.reset()

    def empty_queries(self) -> TrackQueries:
        return TrackQueries.empty(self.model.d_model, self.device)

    def preprocess(self, rgb: np.ndarray) -> Tensor:
        """uint8 (H, W, 3) RGB → (1, 3, h, w) float in [0, 1] at the model's input size
        (bilinear with antialiasing); ValueError on anything else."""
        check_rgb(rgb)
        img = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device)
        img = img.permute(2, 0, 1)[None].float().div_(255.0)
        return resize_to_input(img, self.model.config.model)

    def start_camera_motion(self, rgb: np.ndarray) -> Callable[[], np.ndarray]:
        """Start estimating the image motion (2, 3) from the previous frame to ``rgb``; the
        returned function waits for it (:attr:`overlap_camera_motion`: on a second thread)."""
        if not self.overlap_camera_motion:
            matrix = self._camera_motion.update(rgb)
            return lambda: matrix
        if self._motion_worker is None:
            self._motion_worker = ThreadPoolExecutor(1, thread_name_prefix="camera-motion")
        return self._motion_worker.submit(self._camera_motion.update, rgb).result

    def encode(self, image: Tensor) -> EncodedFrames:
        return self._passes.encode(image)

    def encode_batch(self, images: Tensor) -> list[EncodedFrames]:
        """The encodings of T preprocessed images (T, 3, h, w) from one network call (the
        torch module's ``encode``, or the ONNX graph with a dynamic frame axis), one
        :class:`EncodedFrames` of one frame each, as :meth:`encode` returns them. Batched
        float arithmetic may round differently from T one-image calls."""
        if isinstance(self._passes, OnnxNetwork):
            enc = self._passes.encode_batch(images)
        else:
            enc = self.model.encode(images)
        heat = enc.heatmap
        return [
            EncodedFrames(enc.memory[t : t + 1], enc.memory_pos, enc.token_xy, heat.frame(t))
            for t in range(enc.num_frames)
        ]

    def decode(self, enc: EncodedFrames, queries: TrackQueries) -> FrameOutput:
        """The frame decoded with the track queries (MOTR's one pass; the torch module)."""
        return self.model.decode_frame(enc, 0, queries)

    def decode_checked(
        self, enc: EncodedFrames, queries: TrackQueries, shared_detections: bool
    ) -> tuple[FrameOutput, FrameOutput]:
        """The frame decoded with the track queries and once without them
        (:meth:`~.model.JitTrackModel.decode_frame_checked`)."""
        return self._passes.decode_frame_checked(
            enc, 0, queries, shared_detections=shared_detections
        )

    def propagate(
        self, out: FrameOutput, keep: list[int], other: FrameOutput, keep_other: list[int]
    ) -> TrackQueries:
        """Next frame's queries: rows ``keep`` of ``out`` then ``keep_other`` of ``other``,
        updated together by QIM (reference boxes: their predicted boxes)."""
        device = out.logits.device
        keep_t = torch.as_tensor(keep, dtype=torch.long, device=device)
        other_t = torch.as_tensor(keep_other, dtype=torch.long, device=device)
        return self._passes.propagate_pair(out, keep_t, other, other_t)

    def embed(
        self,
        out: FrameOutput,
        rows: np.ndarray,
        rgb: np.ndarray,
        boxes: np.ndarray,
        colours: np.ndarray,
        batch_stats: bool,
    ) -> np.ndarray:
        """Appearance embeddings (K, E) of queries ``rows`` of ``out`` whose boxes (K, 4
        normalised cxcywh) in the frame ``rgb`` have mean ``colours`` (K, 6); ``batch_stats``:
        the crop CNN normalises by these crops' statistics."""
        hidden = out.hidden[torch.as_tensor(rows, device=out.hidden.device)]
        colours_t = torch.as_tensor(colours, device=hidden.device)
        crops = torch.as_tensor(box_crops(rgb, boxes)) if self.reads_crops else None
        if isinstance(self._passes, OnnxNetwork):
            embedding = self._passes.embed(hidden, colours_t, crops, batch_stats)
        else:
            embedding = self.model.appearance(hidden, colours_t, crops, batch_stats)
        return embedding.float().cpu().numpy()
