"""The frozen trained trackers as perception backends (``jittrack``, ``motr-baseline``).

They run on the rendered onboard frame every step (``needs_image``); identities belong to the
tracker instance and restart at every episode. ``jittrack`` is the env's default perception.
"""

from __future__ import annotations

from jitgym.perception.backends import Frame
from jitgym.tracking.model.track import Track


class TrackerBackend:
    needs_image = True

    def __init__(self, name: str, threads: int | None = None) -> None:
        """threads: torch threads for the tracker; None keeps the process's setting (torch's
        default, or ``OMP_NUM_THREADS``: the benchmark's workers run with 1 each, since two
        processes with 2 threads each on 2 cores are several times slower than 1 each)."""
        from jitgym.tracking.shipped import load_tracker

        self.name = name
        self.tracker = load_tracker(name, threads=threads)
        self.tracker.model.requires_grad_(False)  # frozen: inference only, in eval mode

    def reset(self, seed: int) -> None:
        del seed  # the frozen tracker is deterministic
        self.tracker.reset()

    def update(self, frame: Frame) -> list[Track]:
        if frame.rgb is None:
            raise ValueError(f"the {self.name} backend needs the rendered frame (frame.rgb)")
        return self.tracker.update(frame.rgb)
