"""Observations that are decoded when they are read, not when a dataset is opened.

A camera stream of a recorded dataset (mp4 video, or PNG/JPEG frames) is far larger decoded than on disk. An
episode's frames are therefore a :class:`LazyFrames`: it knows its length, frame shape and dtype, and decodes only
the frames it is indexed with. Cutting episodes into windows (:func:`~more_framework.data.windows.make_windows`)
keeps them lazy as :class:`WindowFrames`, which decode a batch's frames when :meth:`Windows.batch` asks for it.
Anything that needs the whole array still gets it through ``numpy.asarray`` (decoding everything).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch


class LazyFrames:
    """The frames of one episode of one camera, decoded on access. Subclasses implement :meth:`read`."""

    def __init__(self, length: int, frame_shape: tuple[int, ...], dtype=np.uint8):
        self.length = int(length)
        self.frame_shape = tuple(int(n) for n in frame_shape)
        self.dtype = np.dtype(dtype)

    def read(self, indices: np.ndarray) -> np.ndarray:
        """Frames ``indices`` (sorted, unique, in ``[0, len)``) as one ``(len(indices), *frame_shape)`` array."""
        raise NotImplementedError

    def __len__(self) -> int:
        return self.length

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.length, *self.frame_shape)

    @property
    def ndim(self) -> int:
        return 1 + len(self.frame_shape)

    def __getitem__(self, index) -> np.ndarray:
        if isinstance(index, (int, np.integer)):
            i = int(index) + (self.length if index < 0 else 0)
            if not 0 <= i < self.length:
                raise IndexError(f"frame {index} of an episode of {self.length} frames")
            return self.read(np.array([i]))[0]
        idx = np.arange(self.length)[index]  # slices, index arrays and masks, with numpy's checks
        flat = idx.reshape(-1)
        uniq, inverse = np.unique(flat, return_inverse=True)
        frames = self.read(uniq) if len(uniq) else np.zeros((0, *self.frame_shape), self.dtype)
        return frames[inverse].reshape(*idx.shape, *self.frame_shape)

    def __array__(self, dtype=None, copy=None):
        a = self.read(np.arange(self.length))
        return a if dtype is None else a.astype(dtype)

    def tobytes(self) -> bytes:
        return np.asarray(self).tobytes()


class WindowFrames:
    """A lazy ``(N, n_obs, *frame_shape)`` array of windows over the :class:`LazyFrames` of several episodes:
    window ``i`` holds frames ``index[i]`` of episode ``episode[i]``. Indexing with an index tensor decodes those
    windows (a tensor); :meth:`take` selects windows without decoding."""

    def __init__(self, episodes: Sequence[LazyFrames], episode: np.ndarray, index: np.ndarray):
        self.episodes = list(episodes)
        self.episode = np.asarray(episode, dtype=np.int64)
        self.index = np.asarray(index, dtype=np.int64)
        first = self.episodes[0]
        self.frame_shape, self.dtype = first.frame_shape, first.dtype

    def __len__(self) -> int:
        return len(self.episode)

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self), *self.index.shape[1:], *self.frame_shape)

    def take(self, selection) -> WindowFrames:
        sel = _as_numpy_index(selection)
        return WindowFrames(self.episodes, self.episode[sel], self.index[sel])

    def __getitem__(self, selection) -> torch.Tensor:
        sel = _as_numpy_index(selection)
        eps, idx = self.episode[sel], self.index[sel]
        out = np.empty((*idx.shape, *self.frame_shape), self.dtype)
        for e in np.unique(eps):
            rows = eps == e
            out[rows] = self.episodes[e][idx[rows]]
        return torch.from_numpy(out)

    def materialize(self) -> torch.Tensor:
        return self[np.arange(len(self))]


def _as_numpy_index(selection):
    if isinstance(selection, torch.Tensor):
        selection = selection.cpu().numpy()
    return np.asarray(selection)


def take(values, selection):
    """``values[selection]`` that stays lazy for :class:`WindowFrames` (a subset of windows)."""
    return values.take(selection) if isinstance(values, WindowFrames) else values[torch.as_tensor(selection)]


def is_lazy(values) -> bool:
    return isinstance(values, (LazyFrames, WindowFrames))
