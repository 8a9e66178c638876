"""Writing rendered frames to an mp4 file (H.264 through PyAV, which LeRobot already installs)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


class VideoWriter:
    """Streams RGB frames (H, W, 3 uint8) into an mp4; the file appears only when closed cleanly.

    Frames go to ``<path>.part`` first and are renamed on :meth:`close`, so an interrupted run
    never leaves a truncated video under the requested name.
    """

    def __init__(self, path: Path | str, fps: int, overwrite: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} already exists: choose another --video file or delete it")
        if self.path.suffix.lower() != ".mp4":
            raise ValueError(f"--video {self.path}: the file name must end in .mp4")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = int(fps)
        self._tmp = self.path.with_name(self.path.name + ".part")
        self._container = None
        self._stream = None
        self.frames = 0

    def add(self, frame: np.ndarray) -> None:
        import av

        frame = np.ascontiguousarray(frame[..., :3], dtype=np.uint8)
        h, w = frame.shape[:2]
        if self._container is None:
            self._container = av.open(str(self._tmp), mode="w", format="mp4")
            self._stream = self._container.add_stream("libx264", rate=self.fps)
            self._stream.width, self._stream.height = w - w % 2, h - h % 2  # yuv420p needs even sizes
            self._stream.pix_fmt = "yuv420p"
        frame = frame[: self._stream.height, : self._stream.width]
        for packet in self._stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and move the finished file into place."""
        if self._container is None:
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop a partial video."""
        if self._container is not None:
            self._container.close()
            self._container = None
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class FrameRecorder:
    """Wraps an env so every reset and step adds its rendered frame to a :class:`VideoWriter`.

    The env must have ``render_mode="rgb_array"``. Everything else passes through.
    """

    def __init__(self, env, writer: VideoWriter) -> None:
        self.env, self.writer = env, writer

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        self.writer.add(self.env.render())
        return out

    def step(self, action):
        out = self.env.step(action)
        self.writer.add(self.env.render())
        return out

    def __getattr__(self, name):
        return getattr(self.env, name)
