"""Camera frames decoded on access: from an mp4 file (PyAV) or from encoded images (PNG/JPEG bytes, Pillow).

:class:`VideoFrames` is one episode's segment of a video file: frame ``i`` is the frame shown at
``start_s + i / fps``. Reading seeks to the keyframe before the first wanted frame and decodes forward; wanted
frames more than a second apart are reached by a new seek, so a batch of windows costs a few short decodes, not the
whole video. A decoded frame whose time is not within ``tolerance_s`` of the one asked for is an error naming the
file, as LeRobot's own loader does. Open files are kept in a small cache (:data:`OPEN_FILES`).
"""

from __future__ import annotations

import io
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .lazy import LazyFrames

#: video files kept open at once (their demuxers and decoders)
OPEN_FILES = 16
_open: OrderedDict[str, object] = OrderedDict()
_lock = threading.Lock()


class FrameDecodeError(ValueError):
    """A video or image frame that cannot be decoded as the dataset's metadata describes it."""


def _container(path: str):
    import av

    with _lock:
        c = _open.pop(path, None)
        if c is None:
            c = av.open(path)
            while len(_open) >= OPEN_FILES:
                _open.popitem(last=False)[1].close()
        _open[path] = c
        return c


def close_all() -> None:
    """Close every cached video file (tests; long-lived processes that are done with a dataset)."""
    with _lock:
        while _open:
            _open.popitem()[1].close()


class VideoFrames(LazyFrames):
    """``length`` frames of ``path`` from ``start_s`` on, at ``fps``, as uint8 ``(H, W, 3)`` RGB."""

    def __init__(self, path: str | Path, start_s: float, length: int, fps: float, frame_shape: tuple[int, ...],
                 tolerance_s: float = 1e-4):
        super().__init__(length, frame_shape, np.uint8)
        self.path, self.start_s, self.fps, self.tolerance_s = str(path), float(start_s), float(fps), tolerance_s
        self.decoded_frames = 0  # frames converted to arrays so far (what laziness saves shows here)

    def read(self, indices: np.ndarray) -> np.ndarray:
        out = np.empty((len(indices), *self.frame_shape), np.uint8)
        gap = max(1, int(round(self.fps)))  # wanted frames more than a second apart: seek again
        cuts = np.nonzero(np.diff(indices) > gap)[0] + 1
        for run in np.split(np.arange(len(indices)), cuts):
            self._decode_run(indices[run], out, run)
        return out

    def _decode_run(self, wanted: np.ndarray, out: np.ndarray, slots: np.ndarray) -> None:
        c = _container(self.path)
        stream = c.streams.video[0]
        first = self.start_s + wanted[0] / self.fps
        c.seek(max(0, int((first - 0.5 / self.fps) / stream.time_base)), stream=stream, backward=True,
               any_frame=False)
        pos = {int(i): int(s) for i, s in zip(wanted, slots)}
        last = int(wanted[-1])
        for frame in c.decode(stream):
            if frame.time is None:
                continue
            i = int(round((frame.time - self.start_s) * self.fps))
            if i > last:
                break
            if i not in pos:
                continue
            if abs(frame.time - (self.start_s + i / self.fps)) > self.tolerance_s:
                raise FrameDecodeError(f"{self.path}: frame at {frame.time:.6f} s is not at a multiple of 1/{self.fps} "
                                       f"from {self.start_s} s (tolerance {self.tolerance_s} s)")
            img = frame.to_ndarray(format="rgb24")
            if img.shape != self.frame_shape:
                raise FrameDecodeError(f"{self.path}: frames are {img.shape}, the dataset's metadata says "
                                       f"{self.frame_shape}")
            out[pos.pop(i)] = img
            self.decoded_frames += 1
            if not pos:
                return
        if pos:
            missing = sorted(pos)
            raise FrameDecodeError(f"{self.path}: no frame for episode frames {missing[:5]}"
                                   f"{' ...' if len(missing) > 5 else ''} (times from {self.start_s} s at {self.fps} fps);"
                                   " the video is shorter than its episode")


class EncodedImageFrames(LazyFrames):
    """Frames kept as their encoded bytes (PNG or JPEG, as LeRobot stores ``image`` features in parquet) and
    decoded with Pillow when read."""

    def __init__(self, encoded: list[bytes], frame_shape: tuple[int, ...], where: str = ""):
        super().__init__(len(encoded), frame_shape, np.uint8)
        self.encoded, self.where = encoded, where
        self.decoded_frames = 0

    def read(self, indices: np.ndarray) -> np.ndarray:
        from PIL import Image

        out = np.empty((len(indices), *self.frame_shape), np.uint8)
        for j, i in enumerate(indices):
            try:
                img = np.asarray(Image.open(io.BytesIO(self.encoded[i])).convert("RGB"))
            except Exception as e:  # Pillow raises its own UnidentifiedImageError and others
                raise FrameDecodeError(f"{self.where}: frame {i} is not a readable image ({e})") from None
            if img.shape != self.frame_shape:
                raise FrameDecodeError(f"{self.where}: frame {i} is {img.shape}, the dataset's metadata says "
                                       f"{self.frame_shape}")
            out[j] = img
            self.decoded_frames += 1
        return out
