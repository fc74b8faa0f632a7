"""Gymnasium's ``RecordVideo`` wrapper writing its MP4s with the project's video writer.

``gymnasium.wrappers.RecordVideo`` encodes through MoviePy, which the project does not depend
on (MoviePy 2 pins an older Pillow than the one installed). :class:`RecordVideo` is the same
wrapper (triggers, ``video_length``, ``name_prefix``, file names) with each video written by
:class:`jitgym.viz.VideoWriter` (OpenCV, ``mp4v``) instead::

    env = RecordVideo(gym.make("jitgym/Follow-v1", render_mode="rgb_array"), "videos")
"""

from __future__ import annotations

import gc
import os

import gymnasium as gym
from gymnasium import error, logger

from jitgym.viz import VideoWriter


class RecordVideo(gym.wrappers.RecordVideo):
    """``gymnasium.wrappers.RecordVideo`` (same arguments) without MoviePy: the frames of a
    recording are written to ``<video_folder>/<name>.mp4`` when it stops."""

    def __init__(self, env: gym.Env, video_folder: str, **kwargs) -> None:
        if kwargs.get("episode_trigger") is None and kwargs.get("step_trigger") is None:
            # Gymnasium's default, whose module imports MoviePy.
            kwargs["episode_trigger"] = capped_cubic_video_schedule
        try:
            super().__init__(env, video_folder, **kwargs)
        except error.DependencyNotInstalled:
            # Gymnasium's check for MoviePy ends its __init__: the wrapper is set up by then.
            if not hasattr(self, "recorded_frames"):
                raise

    def stop_recording(self) -> None:
        """Write the recorded frames (if any) as an MP4 and stop recording."""
        assert self.recording, "stop_recording was called, but no recording was started"
        if not self.recorded_frames:
            logger.warn("Ignored saving a video as there were zero frames to save.")
        else:
            path = os.path.join(self.video_folder, f"{self._video_name}.mp4")
            with VideoWriter(path, fps=self.frames_per_sec) as video:
                for frame in self.recorded_frames:
                    video.write(frame)
        self.recorded_frames = []
        self.recording = False
        self._video_name = None
        if self.gc_trigger and self.gc_trigger(self.episode_id):
            gc.collect()


def capped_cubic_video_schedule(episode_id: int) -> bool:
    """Record episodes 0, 1, 8, 27, ... (the cubes) below 1,000, then every 1,000th: Gymnasium's
    default schedule (``gymnasium.utils.save_video.capped_cubic_video_schedule``)."""
    if episode_id < 1000:
        return round(episode_id ** (1.0 / 3)) ** 3 == episode_id
    return episode_id % 1000 == 0
