"""The frozen trained trackers as perception backends (``jittrack``, ``motr-baseline``).

They run on the rendered onboard frame every step (``needs_image``); identities belong to the
tracker instance and restart at every episode. ``jittrack`` is the env's default perception.
"""

from __future__ import annotations

from jitgym.types import Frame, Track


class TrackerBackend:
    needs_image = True

    def __init__(
        self, name: str, threads: int | None = None, backend: str = "auto", rule: str = "shipped"
    ) -> None:
        """threads: the tracker's CPU threads; None takes the process's torch setting (torch's
        default, or ``OMP_NUM_THREADS``: the benchmark's workers run with 1 each, since two
        processes with 2 threads each on 2 cores are several times slower than 1 each) without
        changing it: with the onnx backend the graphs use that many and torch one fewer, during
        the tracker's step only (``JitTrackTracker.torch_threads``).
        backend: the network's runner, ``auto`` (ONNX Runtime when installed), ``onnx`` or
        ``torch`` (:func:`~jitgym.tracking.shipped.load_tracker`).
        rule: the run time, ``shipped`` (the file's) or ``motr`` (MOTR's track-query rule over
        the same weights). Pass any of them through the env's ``perception_kwargs``."""
        import torch

        from jitgym.tracking.model.runtime import torch_threads_beside_onnx
        from jitgym.tracking.shipped import load_tracker

        self.name = name
        self.tracker = load_tracker(name, threads=threads, backend=backend, rule=rule)
        self.tracker.model.requires_grad_(False)  # frozen: inference only, in eval mode
        if threads is None and self.tracker.backend == "onnx":
            # The graphs were built on the process's threads; torch runs the rest of a step on
            # one fewer during the step only (a second torch thread beside the graphs' threads
            # made the env's tracker step slower), and the process keeps its setting.
            self.tracker.torch_threads = torch_threads_beside_onnx(torch.get_num_threads())

    def reset(self, seed: int) -> None:
        del seed  # the frozen tracker is deterministic
        self.tracker.reset()

    def update(self, frame: Frame) -> list[Track]:
        if frame.rgb is None:
            raise ValueError(f"the {self.name} backend needs the rendered frame (frame.rgb)")
        return self.tracker.update(frame.rgb)
