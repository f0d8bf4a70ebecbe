"""Headless mp4 capture (imageio-ffmpeg's bundled ffmpeg) and PNG stills, written atomically."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from retrieval.errors import ValidationError
from retrieval.files import atomic_path

__all__ = ["VideoSpec", "VideoWriter", "draw_polyline", "write_png"]


@dataclass(frozen=True)
class VideoSpec:
    """What to record.

    Parameters
    ----------
    path : str
        Output ``.mp4``.
    width, height : int
        Frame size (even numbers: yuv420p).
    fps : float
        Frame rate of the file; one frame per ``1 / fps`` seconds of simulated time.
    camera : robots.ViewCamera or None
        None: the simulation's default external view.
    draw_path : bool
        Overlay the planned path.
    """

    path: str
    width: int = 480
    height: int = 360
    fps: float = 30.0
    camera: object = None
    draw_path: bool = True

    def __post_init__(self):
        if not str(self.path).lower().endswith(".mp4"):
            raise ValidationError("video.path", self.path, "expected a .mp4 file name")
        for k in ("width", "height"):
            v = getattr(self, k)
            if int(v) != v or v < 16 or int(v) % 2:
                raise ValidationError(f"video.{k}", v, "expected an even integer >= 16")
        if not 1 <= float(self.fps) <= 120:
            raise ValidationError("video.fps", self.fps, "expected 1..120 frames per second")

    @classmethod
    def coerce(cls, video):
        """Accept a path, a mapping of fields, or a VideoSpec (None stays None)."""
        if video is None or isinstance(video, cls):
            return video
        if isinstance(video, dict):
            return cls(**video)
        return cls(str(video))


def draw_polyline(img, uv, color=(255, 40, 40), thickness=2):
    """Draw pixel polyline ``uv`` (n, 2) into ``img`` (H, W, 3) in place (OpenCV)."""
    import cv2  # heavy optional dependency (perception extra)

    pts = np.asarray(uv, float)
    good = np.all(np.isfinite(pts), axis=1)
    pts = np.round(pts[good]).astype(np.int32)
    if len(pts) >= 2:
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, color, thickness, cv2.LINE_AA)
    return img


class VideoWriter:
    """Frames to an mp4 through a temporary file in the target folder, moved in on close."""

    def __init__(self, spec):
        import imageio_ffmpeg  # optional dependency (sim extra), video only

        self.spec = spec
        self.path = Path(spec.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            dir=self.path.parent, prefix=f".{self.path.stem}.", suffix=".mp4"
        )
        os.close(fd)
        self._tmp = tmp
        self._gen = imageio_ffmpeg.write_frames(
            tmp,
            (spec.width, spec.height),
            fps=float(spec.fps),
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=2,
            quality=6,
            ffmpeg_log_level="error",
        )
        self._gen.send(None)
        self.n_frames = 0

    def add(self, frame):
        f = np.ascontiguousarray(frame, dtype=np.uint8)
        if f.shape != (self.spec.height, self.spec.width, 3):
            raise ValidationError("frame", f.shape, "frame size differs from the video's")
        self._gen.send(f)
        self.n_frames += 1

    def close(self, keep=True):
        if self._gen is None:
            return
        try:
            self._gen.close()
        finally:
            self._gen = None
        if keep and self.n_frames > 0:
            os.replace(self._tmp, self.path)
        elif os.path.exists(self._tmp):
            os.unlink(self._tmp)


def write_png(path, img):
    """Write an RGB image atomically."""
    import imageio.v3 as iio  # optional dependency (sim extra), for this writer only

    with atomic_path(path) as tmp:
        iio.imwrite(tmp, np.asarray(img, dtype=np.uint8), extension=".png")
    return str(Path(path))
