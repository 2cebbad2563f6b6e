"""The true-offset metric of SPEC §6, pure.

Each controller step takes the true (noise-free) offset (ex, ey) and q = (ex² + ey²)/2;
a window's RMS is sqrt(mean q) over 1 s (50 steps at 20 ms); the reported error is the mean
of the windows' RMS. The Euclidean RMS sqrt(mean(ex² + ey²)) over the whole run is logged too.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def windowed_rms(offsets_px: FloatArray, window_steps: int) -> FloatArray:
    """RMS of q per window, offsets (B, n, 2) → (B, n // window); a partial tail is dropped."""
    q = 0.5 * (offsets_px**2).sum(axis=-1)
    n_windows = q.shape[-1] // window_steps
    windows = q[..., : n_windows * window_steps].reshape(*q.shape[:-1], n_windows, window_steps)
    return np.asarray(np.sqrt(windows.mean(axis=-1)))


def euclidean_rms(offsets_px: FloatArray) -> FloatArray:
    """sqrt(mean(ex² + ey²)) over all steps, offsets (B, n, 2) → (B,)."""
    return np.asarray(np.sqrt((offsets_px**2).sum(axis=-1).mean(axis=-1)))


class ErrorAccumulator:
    """The same metric accumulated step by step for B runs, without storing the offsets."""

    def __init__(self, batch: int, n_steps: int, window_steps: int) -> None:
        self.window_steps = window_steps
        self._n_windows = n_steps // window_steps
        self._window_q = np.zeros((batch, self._n_windows))
        self._current = np.zeros((batch, 2))  # Σ (ex², ey²) of the running window
        self._squared = np.zeros((batch, 2))
        self._total = np.zeros(batch)
        self._steps = 0

    def add(self, offset_px: FloatArray) -> None:
        """One step's true offsets (B, 2)."""
        np.multiply(offset_px, offset_px, out=self._squared)
        self._current += self._squared
        self._steps += 1
        if self._steps % self.window_steps == 0:
            self._close_window()

    def _close_window(self) -> None:
        summed = self._current.sum(axis=1)
        self._total += summed
        window = self._steps // self.window_steps - 1
        if window < self._n_windows:
            self._window_q[:, window] = 0.5 * summed / self.window_steps
        self._current[...] = 0.0

    def window_rms(self) -> FloatArray:
        """(B, n_windows) RMS of q per completed window."""
        return np.asarray(np.sqrt(self._window_q))

    def rms_px(self) -> FloatArray:
        """The reported error: mean over windows of the window RMS, (B,)."""
        return np.asarray(self.window_rms().mean(axis=1))

    def rms_euclid_px(self) -> FloatArray:
        """sqrt(mean(ex² + ey²)) over all steps so far, (B,)."""
        total = self._total + self._current.sum(axis=1)
        return np.asarray(np.sqrt(total / max(self._steps, 1)))
