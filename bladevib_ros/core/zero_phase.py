"""Zero-phase IIR filtering of a stream of arrays in bounded memory: forward, then backward over blocks.

Forward-backward filtering (as :func:`scipy.signal.sosfiltfilt`): y = H x forward, z = H y
backward, gain |H(f)|^2 and no phase. The anticausal backward pass
z_t = sum_{k >= 0} h_k y_{t+k} is truncated where h has decayed to ``TAIL`` of its peak
(``pad`` samples, :func:`decay_samples`) and run over blocks (Powell & Chau 1991, "A
technique for realizing linear phase IIR filters", IEEE Trans. Signal Processing 39(11)):
memory ``block + pad`` arrays, delay at most as many samples (:class:`BlockFiltFilt`).
"""
from __future__ import annotations

from collections import deque

import cv2
import numpy as np
from scipy import signal

TAIL = 1e-2  # the backward pass' truncation: relative error at a block's end, less inside


def decay_samples(sos: np.ndarray, tail: float = TAIL, limit: int = 100_000) -> int:
    """Samples after which the impulse response of ``sos`` stays below ``tail`` x its peak."""
    impulse = np.zeros(limit)
    impulse[0] = 1.0
    h = np.abs(signal.sosfilt(sos, impulse))
    return int(np.nonzero(h > tail * h.max())[0][-1]) + 1


class SosArray:
    """A second-order-section cascade run on whole 2-D float32 arrays (direct form II transposed), a state per element."""

    def __init__(self, sos: np.ndarray, shape: tuple[int, int]):
        self.sos = sos.astype(np.float32)
        self.z = np.zeros((len(sos), 2) + tuple(shape), np.float32)

    def step(self, x: np.ndarray) -> np.ndarray:
        # cv2.scaleAdd (a * src1 + src2) makes no temporaries: a third of numpy's time
        for k, (b0, b1, b2, _, a1, a2) in enumerate(self.sos):
            z0, z1 = self.z[k]
            y = cv2.scaleAdd(x, float(b0), z0)
            z0[...] = cv2.scaleAdd(x, float(b1), cv2.scaleAdd(y, float(-a1), z1))
            z1[...] = cv2.scaleAdd(x, float(b2), y * float(-a2))
            x = y
        return x


class BlockFiltFilt:
    """Streaming zero-phase filter: :meth:`push` one array per sample, get the arrays now final, in order.

    The backward pass runs over blocks of ``block`` samples, each started with a zero state
    ``pad`` samples after its end. At both ends the input is extended by its odd reflection
    about the end sample (as :func:`scipy.signal.sosfiltfilt` pads) over ``pad // 2`` samples,
    then held for ``pad``, so that the first samples' forward pass and the last samples'
    backward pass start where the filter has settled (a held value alone, without the
    reflection, leaves an in-band sinusoid wrong over the last second).
    """

    def __init__(self, sos: np.ndarray, shape: tuple[int, int], pad: int | None = None, block: int | None = None):
        self.sos = np.asarray(sos, np.float64)
        self.shape = tuple(shape)
        self.pad = decay_samples(self.sos) if pad is None else pad
        self.block = block or max(self.pad, 1)
        self._forward = SosArray(self.sos, self.shape)
        self._y: list[np.ndarray] = []
        self._x: deque[np.ndarray] = deque(maxlen=self.pad // 2 + 1)  # the first, then the last inputs: the ends' reflections
        self._started = False

    def push(self, x: np.ndarray) -> list[np.ndarray]:
        x = np.asarray(x, np.float32)
        self._x.append(x)
        if self._started:
            self._y.append(self._forward.step(x))
        elif len(self._x) == self._x.maxlen:
            self._start()
        return self._backward(self.block) if len(self._y) >= self.block + self.pad else []

    def flush(self) -> list[np.ndarray]:
        """The remaining samples, the input extended past the end."""
        if not self._x:
            return []
        if not self._started:
            self._start()
        n_out = len(self._y)
        for x in self._extension(reversed(self._x)):
            self._y.append(self._forward.step(x))
        out = self._backward(n_out)
        self._y.clear()
        return out

    def _start(self) -> None:
        """The forward filter settled on the reflection before the first sample, then run over what came."""
        for x in reversed(list(self._extension(iter(self._x)))):
            self._forward.step(x)
        self._y = [self._forward.step(x) for x in self._x]
        self._started = True

    def _extension(self, inward) -> list[np.ndarray]:
        """Past an end (``inward``: the samples from that end on): odd reflection, then held for ``pad``."""
        end, *rest = inward
        ext = [2 * end - x for x in rest]
        return ext + [ext[-1] if ext else end] * self.pad

    def _backward(self, n_out: int) -> list[np.ndarray]:
        back = SosArray(self.sos, self.shape)
        for k in range(len(self._y) - 1, -1, -1):
            z = back.step(self._y[k])
            if k < n_out:
                self._y[k] = z  # y_k is used: its place holds the output
        out = self._y[:n_out]
        del self._y[:n_out]
        return out
