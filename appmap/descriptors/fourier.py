"""Fourier Signature (Menegatti et al. 2004): the first DFT coefficients of every panorama row.

Rotating the robot shifts the panorama's columns, which multiplies every row's ``k``-th DFT
coefficient by a phase ``exp(j k theta)`` and leaves its modulus alone: the moduli are the
rotation-invariant *position* vector, the complex coefficients the *orientation* record.

The position vector, by default: the moduli of ``k = 1 .. K-1`` (the row means, ``k = 0``,
carry exposure, vignetting and lamp brightness rather than place), each square-rooted (a
variance-stabilising compression: the strong low harmonics no longer outweigh the rest), the
vector scaled to unit norm (a global gain drops out).  Measured in docs/generalization.md;
``paper = true`` gives the seed's vector, the raw moduli of ``k = 0 .. K-1``.

Heading convention (CONVENTIONS): if the robot turns counter-clockwise by ``theta`` a fixed world
feature moves to lower column indices, ``query[:, c] = reference[:, c + s]`` with
``s = theta * cols / (2 pi)``.  Then ``Q_k = R_k exp(+j 2 pi k s / cols) = R_k exp(+j k theta)``,
so the circular cross-correlation

    c(theta) = sum_rows sum_k w_k Re(Q_k conj(R_k) exp(-j k theta))

peaks at the heading.  It is a trigonometric polynomial of degree ``K - 1``; it is searched on a
fine grid (one zero-padded FFT of the cross-spectrum) and the best grid point refined by Newton
steps on the analytic polynomial.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from appmap.descriptors._shared import check_panoramas, maximise_trig_poly, maximise_trig_polys
from appmap.descriptors.base import DescriptorBatch
from appmap.errors import ConfigError

__all__ = ["FourierParams", "FourierSignature"]


@dataclass(frozen=True, slots=True)
class FourierParams:
    """Parameters of the Fourier Signature.

    coefficients : int
        ``K``, DFT coefficients kept per row (k = 0 .. K-1); ``1 <= K <= cols // 2 + 1``.
    heading_grid : int
        Points of the coarse heading search over a full turn (the zero-padded FFT length).
    newton_steps : int
        Newton refinements of the heading after the coarse search.
    paper : bool
        True: the position vector of the seeds (raw moduli of ``k = 0 .. K-1``); False (the
        default): square-rooted moduli of ``k = 1 .. K-1`` scaled to unit norm.
    """

    coefficients: int = 16
    heading_grid: int = 2048
    newton_steps: int = 4
    paper: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.coefficients, int) or self.coefficients < 1:
            raise ConfigError(
                f"fourier coefficients must be a positive int, got {self.coefficients!r}")
        if not isinstance(self.heading_grid, int) or self.heading_grid < 8:
            raise ConfigError(
                f"fourier heading_grid must be an int >= 8, got {self.heading_grid!r}")
        if not isinstance(self.newton_steps, int) or self.newton_steps < 0:
            raise ConfigError(
                f"fourier newton_steps must be an int >= 0, got {self.newton_steps!r}")
        if not isinstance(self.paper, bool):
            raise ConfigError(f"fourier paper must be true or false, got {self.paper!r}")
        if not self.paper and self.coefficients < 2:
            raise ConfigError("fourier coefficients must be >= 2 (k = 0 is not used unless "
                              "paper = true)")


class FourierSignature:
    """Fourier Signature descriptor (name ``"fourier"``).

    ``describe`` gives ``position`` (n, rows*(K-1)) float32 (square-rooted moduli of
    ``k = 1 .. K-1``, row-major, unit norm; with ``paper``: (n, rows*K), the raw moduli) and
    ``orientation`` (n, rows, K) complex64 (the coefficients, unnormalised DFT of pixel values).

    The DFT of the first ``K`` bins is a matrix product per panorama with a precomputed float32
    ``(cols, 2K)`` cos/-sin matrix whose interleaved output is read as complex64 without a copy;
    for ``K << cols`` that is about twice as fast as an FFT per row.
    """

    name: ClassVar[str] = "fourier"
    needs_fit: ClassVar[bool] = False

    #: Panoramas per matrix product; keeps the working set in cache.
    _CHUNK = 256

    def __init__(self, params: FourierParams | None = None) -> None:
        self.params = params or FourierParams()
        self._basis: np.ndarray | None = None
        self._cols: int | None = None

    def _dft_matrix(self, cols: int) -> np.ndarray:
        if self._basis is None or self._cols != cols:
            k = self.params.coefficients
            if k > cols // 2 + 1:
                raise ConfigError(
                    f"fourier coefficients {k} exceed cols // 2 + 1 = {cols // 2 + 1} "
                    f"for {cols} columns"
                )
            angle = 2.0 * np.pi * np.outer(np.arange(cols), np.arange(k)) / cols
            basis = np.empty((cols, 2 * k), dtype=np.float32)
            basis[:, 0::2] = np.cos(angle)
            basis[:, 1::2] = -np.sin(angle)
            self._basis, self._cols = basis, cols
        return self._basis

    def fit(self, panoramas: np.ndarray) -> None:
        """No-op: the Fourier Signature needs no training."""

    def describe(self, panoramas: np.ndarray) -> DescriptorBatch:
        """Describe panoramas.

        Parameters
        ----------
        panoramas : (n, rows, cols) float32
            Grey panoramas (intensities, or the homomorphic filter's standardised log
            image), CONVENTIONS orientation.

        Returns
        -------
        DescriptorBatch
            ``position`` (n, rows*K) float32, ``orientation`` (n, rows, K) complex64.
        """
        images = check_panoramas(panoramas)
        n, rows, cols = images.shape
        k = self.params.coefficients
        basis = self._dft_matrix(cols)
        coeffs = np.empty((n, rows, 2 * k), dtype=np.float32)
        moduli = np.empty((n, rows, k), dtype=np.float32)
        for start in range(0, n, self._CHUNK):
            # a stacked product: one (rows, cols) x (cols, 2K) product per panorama, so a
            # panorama's coefficients are the same bits whatever block it comes in (one
            # product over all rows of a block tiles them by the block's size, and BLAS
            # kernels round a tile's edge rows differently)
            end = start + self._CHUNK
            out = np.matmul(images[start:end], basis, out=coeffs[start:end])
            mod = moduli[start:end]
            np.multiply(out[..., 0::2], out[..., 0::2], out=mod)
            mod += out[..., 1::2] * out[..., 1::2]
            np.sqrt(mod, out=mod)
        orientation = coeffs.view(np.complex64)
        if self.params.paper:
            return DescriptorBatch(position=moduli.reshape(n, rows * k), orientation=orientation)
        position = np.sqrt(moduli[:, :, 1:]).reshape(n, rows * (k - 1))
        norm = np.sqrt(np.einsum("ij,ij->i", position, position))
        norm[norm == 0] = 1.0
        position /= norm[:, None]
        return DescriptorBatch(position=position, orientation=orientation)

    def heading_rad(self, query: np.ndarray, reference: np.ndarray) -> float:
        """Query yaw minus reference yaw from two orientation records.

        Parameters
        ----------
        query, reference : (rows, K) complex
            Orientation rows of two descriptors of panoramas of the same shape.

        Returns
        -------
        float
            Heading in radians, counter-clockwise positive, in (-pi, pi].
        """
        q = np.asarray(query)
        r = np.asarray(reference)
        if q.shape != r.shape or q.ndim != 2:
            raise ValueError(f"orientation shapes {q.shape} and {r.shape} must be equal (rows, K)")
        # k = 0 carries no phase; the conjugate bins -k add the same real part again.
        cross = np.sum(q[:, 1:].astype(np.complex128) * np.conj(r[:, 1:]), axis=0)
        freqs = np.arange(1, q.shape[1])
        if freqs.size == 0 or not np.any(cross):
            return 0.0
        return maximise_trig_poly(
            cross, freqs, self.params.heading_grid, newton_steps=self.params.newton_steps
        )

    def headings_rad(self, query: np.ndarray, references: np.ndarray) -> np.ndarray:
        """:meth:`heading_rad` of one query against several references at once (the same
        angles to the last bit).

        Parameters
        ----------
        query : (rows, K) complex
        references : (n, rows, K) complex

        Returns
        -------
        (n,) float64 ndarray
        """
        q = np.asarray(query)
        r = np.asarray(references)
        if r.ndim != 3 or r.shape[1:] != q.shape or q.ndim != 2:
            raise ValueError(f"orientation shapes {q.shape} and {r.shape} must be (rows, K) and "
                             "(n, rows, K)")
        out = np.zeros(r.shape[0])
        freqs = np.arange(1, q.shape[1])
        if freqs.size == 0 or r.shape[0] == 0:
            return out
        cross = np.sum(q[None, :, 1:].astype(np.complex128) * np.conj(r[:, :, 1:]), axis=1)
        some = np.any(cross, axis=1)
        if some.any():
            out[some] = maximise_trig_polys(cross[some], freqs, self.params.heading_grid,
                                            newton_steps=self.params.newton_steps)
        return out

    def state(self) -> dict[str, np.ndarray]:
        """Empty: nothing is learned."""
        return {}

    def load_state(self, arrays: dict[str, np.ndarray]) -> None:
        """Accept only an empty state."""
        if arrays:
            raise ValueError(f"fourier descriptor has no state, got keys {sorted(arrays)}")
