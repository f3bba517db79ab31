"""Rotational PCA: the eigenspace of spinning images (Jogan & Leonardis), seed 001 eqs. 3-13.

Every map panorama ``x_p`` (``rows x cols``, ``p = 1..P``) is considered in ``N`` rotations, shifts
by ``L = cols / N`` columns.  The covariance of the ``P N`` rotated copies is block circulant
(eq. 4); instead of one ``M x M`` (``M = rows * cols``) problem it decouples in the azimuthal
Fourier domain:

* Take the unitary DFT of every row along azimuth, ``X_p[r, m]``.  A rotation by ``i`` steps
  multiplies bin ``m`` by ``exp(j 2 pi m i / N)``, so averaging outer products over the ``N``
  rotations cancels every pair of bins that differ modulo ``N``.  The covariance splits into
  ``N`` blocks, one per *rotation frequency* ``q = m mod N``, each of size ``D = rows * L``:
  ``S_q = (1/P) sum_p y_p y_p^H`` with ``y_p = X_p[:, m = q, q + N, ...]``.
* Each block is a Hermitian eigenproblem, solved either directly (``D x D``) or through the
  ``P x P`` Gram matrix ``(1/P) Y^H Y`` (eqs. 5-10), whichever is smaller.  Its eigenvectors are
  complex eigen-images whose DFT lives in class ``q`` only.
* Class ``N - q`` is the complex conjugate of class ``q``: only ``q = 0 .. N/2`` are solved.  A
  component of class ``0 < q < N/2`` stands for a pair of real principal directions (its real and
  imaginary parts) of equal variance; classes ``0`` and ``N/2`` give one each.
* The mean over all rotations lies in class 0 only (bins ``m = 0 mod N``); it is subtracted
  there, consistently in ``fit`` and ``describe``.
* The ``components`` eigenvectors of largest eigenvalue over all classes are kept.

A panorama's projections ``a_i`` are complex.  Rotating it by ``i`` whole steps multiplies
``a_i`` by ``exp(j 2 pi q_i i / N)`` (eq. 12): the moduli are the rotation-invariant
``position``, the complex projections the ``orientation``.  Heading: the reference projections
are rotated through all ``N`` steps (one length-``N`` FFT of the cross terms, eq. 13 resolution
``360 / N`` degrees), and the best step is refined by Newton steps on the trigonometric
polynomial ``sum_i w_i Re(a_i conj(b_i) exp(-j q_i theta))``.  For ``N = cols`` (full rotation)
class ``q`` is the single bin ``m = q``, the polynomial is exact for any rotation and the
refinement reaches sub-pixel precision; for ``N < cols`` it assumes that the lowest bin of each
class dominates, which holds for smooth images.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from appmap.descriptors._shared import check_panoramas, maximise_trig_poly
from appmap.descriptors.base import DescriptorBatch
from appmap.errors import ConfigError

__all__ = ["PCAParams", "RotationalPCA"]

#: Eigenproblems up to this size are solved in one batched call for all classes.
_BATCHED_MAX_DIM = 160
#: Eigenvalues below this fraction of the largest are treated as zero (rank deficiency; the
#: float32 data leave noise of ~1e-7 there).
_RELATIVE_TOLERANCE = 1e-6


@dataclass(frozen=True, slots=True)
class PCAParams:
    """Parameters of rotational PCA.

    rotations : int or None
        ``N``, rotations of each map panorama (steps of ``cols / N`` columns); must divide the
        panorama width.  None means ``cols`` (full rotation, one-column steps).
    components : int
        Complex eigenvectors kept (the length of the position vector); fewer are kept when the
        map has fewer non-zero eigenvalues.
    newton_steps : int
        Newton refinements of the heading between rotation steps (0: the step grid only).
    """

    rotations: int | None = None
    components: int = 100
    newton_steps: int = 4

    def __post_init__(self) -> None:
        if self.rotations is not None and (not isinstance(self.rotations, int)
                                           or self.rotations < 1):
            raise ConfigError(
                f"pca rotations must be a positive int or None, got {self.rotations!r}")
        if not isinstance(self.components, int) or self.components < 1:
            raise ConfigError(f"pca components must be a positive int, got {self.components!r}")
        if not isinstance(self.newton_steps, int) or self.newton_steps < 0:
            raise ConfigError(f"pca newton_steps must be an int >= 0, got {self.newton_steps!r}")



class RotationalPCA:
    """Rotational PCA descriptor (name ``"pca"``); ``fit`` on the map's panoramas first.

    After ``fit`` (or ``load_state``):

    basis : (k, rows, L) complex64
        Eigen-images in class coordinates: ``basis[i, r, l]`` is the unitary azimuthal DFT bin
        ``m = classes[i] + l N`` of row ``r``.
    classes : (k,) int64
        Rotation frequency ``q`` of each component, in ``0 .. N/2``.
    eigenvalues : (k,) float64
        Variance along each component (per real direction), decreasing.
    mean : (rows, L) complex64
        Class-0 bins of the mean over all rotated map panoramas.
    """

    name: ClassVar[str] = "pca"
    needs_fit: ClassVar[bool] = True

    #: Panoramas projected together in ``describe`` (bounds the gathered work array).
    _CHUNK = 64

    def __init__(self, params: PCAParams | None = None) -> None:
        self.params = params or PCAParams()
        self.basis: np.ndarray | None = None
        self.classes: np.ndarray | None = None
        self.eigenvalues: np.ndarray | None = None
        self.mean: np.ndarray | None = None
        self._shape: tuple[int, int, int] | None = None  # rows, cols, rotations

    # ------------------------------------------------------------------ fitting

    def _rotations_for(self, cols: int) -> int:
        n_rot = self.params.rotations or cols
        if cols % n_rot:
            raise ConfigError(f"pca rotations {n_rot} must divide the panorama width {cols}")
        return n_rot

    @staticmethod
    def _class_view(spectrum: np.ndarray, n_rot: int) -> np.ndarray:
        """(n, rows, cols) azimuthal DFT -> (n, rows, L, N).

        Bin ``m = l N + q`` lands at ``[..., l, q]``.
        """
        n, rows, cols = spectrum.shape
        return spectrum.reshape(n, rows, cols // n_rot, n_rot)

    def fit(self, panoramas: np.ndarray) -> None:
        """Build the eigenspace of the map's panoramas in all ``N`` rotations.

        Parameters
        ----------
        panoramas : (P, rows, cols) float32
            The map's panoramas, CONVENTIONS orientation.
        """
        import scipy.fft  # here, not with the registry: a run without PCA never needs scipy
        import scipy.linalg
        images = check_panoramas(panoramas)
        count, rows, cols = images.shape
        n_rot = self._rotations_for(cols)
        length = cols // n_rot
        dim = rows * length
        n_classes = n_rot // 2 + 1
        spectrum = scipy.fft.fft(images, axis=2, norm="ortho")
        classes = self._class_view(spectrum, n_rot)[..., :n_classes]  # (P, rows, L, Q)
        mean = classes[..., 0].mean(axis=0)  # (rows, L)
        # A[q] is the (D, P) data matrix of class q: columns are the panoramas' class vectors.
        data = np.ascontiguousarray(classes.transpose(3, 1, 2, 0)).reshape(n_classes, dim, count)
        data[0] -= mean.reshape(dim, 1)
        keep = min(self.params.components, n_classes * min(dim, count))

        values: list[np.ndarray] = []
        vectors: list[np.ndarray] = []
        owners: list[np.ndarray] = []
        use_gram = count < dim
        small = min(dim, count)
        if small <= _BATCHED_MAX_DIM:
            if use_gram:
                gram = np.conj(data.transpose(0, 2, 1)) @ data / count  # (Q, P, P)
                lam, alpha = np.linalg.eigh(gram.astype(np.complex128))
            else:
                cov = data @ np.conj(data.transpose(0, 2, 1)) / count  # (Q, D, D)
                lam, alpha = np.linalg.eigh(cov.astype(np.complex128))
            for q in range(n_classes):
                values.append(lam[q])
                vectors.append(alpha[q])
                owners.append(np.full(lam.shape[1], q))
        else:
            top = min(keep, small)
            for q in range(n_classes):
                a = data[q]
                matrix = (np.conj(a.T) @ a if use_gram else a @ np.conj(a.T)) / count
                lam, alpha = scipy.linalg.eigh(
                    matrix.astype(np.complex128), subset_by_index=[small - top, small - 1]
                )
                values.append(lam)
                vectors.append(alpha)
                owners.append(np.full(lam.shape[0], q))
        all_values = np.concatenate(values)
        all_owners = np.concatenate(owners)
        column = np.concatenate([np.arange(v.shape[0]) for v in values])
        order = np.lexsort((all_owners, -all_values))  # largest first; ties by class
        largest = max(float(all_values[order[0]]), 0.0) if order.size else 0.0
        order = [i for i in order if all_values[i] > _RELATIVE_TOLERANCE * largest][:keep]
        if not order:
            raise ConfigError(f"pca found no variance in {count} panoramas of {rows}x{cols}")

        basis = np.empty((len(order), dim), dtype=np.complex128)
        for out, i in enumerate(order):
            q, j = int(all_owners[i]), int(column[i])
            v = vectors[q][:, j]
            if use_gram:  # eigen-image = A alpha / sqrt(P lambda)
                v = data[q].astype(np.complex128) @ v / math.sqrt(count * all_values[i])
            basis[out] = v / np.linalg.norm(v)
        self.basis = basis.reshape(len(order), rows, length).astype(np.complex64)
        self.classes = all_owners[order].astype(np.int64)
        self.eigenvalues = all_values[order].astype(np.float64)
        self.mean = mean.astype(np.complex64)
        self._shape = (rows, cols, n_rot)

    # ------------------------------------------------------------------ projection

    def _require_fit(self) -> tuple[int, int, int]:
        if self._shape is None:
            raise RuntimeError("rotational PCA must be fitted (or loaded) before use")
        return self._shape

    @property
    def rotations(self) -> int:
        """``N`` of the fitted eigenspace."""
        return self._require_fit()[2]

    @property
    def phase_lags_rad(self) -> np.ndarray:
        """(k,) float64: phase change of each projection per rotation step (eq. 11),
        ``2 pi q / N``; a turn by ``i`` steps multiplies projection ``j`` by
        ``exp(1j * i * phase_lags_rad[j])`` (eq. 12)."""
        _, _, n_rot = self._require_fit()
        assert self.classes is not None
        return 2.0 * math.pi * self.classes / n_rot

    def project(self, panoramas: np.ndarray) -> np.ndarray:
        """Complex projections of panoramas on the eigenspace.

        Parameters
        ----------
        panoramas : (n, rows, cols) float32

        Returns
        -------
        (n, k) complex64 ndarray
        """
        import scipy.fft
        rows, cols, n_rot = self._require_fit()
        images = check_panoramas(panoramas)
        if images.shape[1:] != (rows, cols):
            raise ValueError(
                f"eigenspace built for {rows}x{cols} panoramas, "
                f"got {images.shape[1]}x{images.shape[2]}"
            )
        assert self.basis is not None and self.classes is not None and self.mean is not None
        n = images.shape[0]
        conj_basis = np.conj(self.basis)  # (k, rows, L)
        offset = np.einsum("krl,rl->k", conj_basis[self.classes == 0], self.mean)
        out = np.empty((n, self.basis.shape[0]), dtype=np.complex64)
        for start in range(0, n, self._CHUNK):
            spectrum = scipy.fft.fft(images[start : start + self._CHUNK], axis=2, norm="ortho")
            gathered = self._class_view(spectrum, n_rot)[..., self.classes]  # (c, rows, L, k)
            proj = np.einsum("nrlk,krl->nk", gathered, conj_basis, optimize=True)
            proj[:, self.classes == 0] -= offset
            out[start : start + self._CHUNK] = proj
        return out

    def describe(self, panoramas: np.ndarray) -> DescriptorBatch:
        """Describe panoramas by their projections.

        Parameters
        ----------
        panoramas : (n, rows, cols) float32

        Returns
        -------
        DescriptorBatch
            ``position`` (n, k) float32 moduli, ``orientation`` (n, k) complex64 projections.
        """
        proj = self.project(panoramas)
        return DescriptorBatch(position=np.abs(proj).astype(np.float32), orientation=proj)

    def reconstruct(self, projections: np.ndarray) -> np.ndarray:
        """Panoramas from projections (the orthogonal projection on the kept subspace).

        Parameters
        ----------
        projections : (n, k) complex

        Returns
        -------
        (n, rows, cols) float32 ndarray
        """
        import scipy.fft
        rows, cols, n_rot = self._require_fit()
        assert self.basis is not None and self.classes is not None and self.mean is not None
        proj = np.asarray(projections, dtype=np.complex128)
        spectrum = np.zeros((proj.shape[0], rows, cols // n_rot, n_rot), dtype=np.complex128)
        spectrum[..., 0] += self.mean
        for i, q in enumerate(self.classes):
            term = proj[:, i, None, None] * self.basis[i]
            spectrum[..., q] += term
            if 0 < q < n_rot - q:  # the conjugate class N - q: bin cols - m
                mirrored = np.conj(term[..., ::-1])  # l -> L - 1 - l
                spectrum[..., n_rot - q] += mirrored
        flat = spectrum.reshape(proj.shape[0], rows, cols)
        return scipy.fft.ifft(flat, axis=2, norm="ortho").real.astype(np.float32)

    # ------------------------------------------------------------------ heading

    def heading_rad(self, query: np.ndarray, reference: np.ndarray) -> float:
        """Query yaw minus reference yaw from two projection vectors.

        Parameters
        ----------
        query, reference : (k,) complex
            Orientation rows (projections) of two panoramas.

        Returns
        -------
        float
            Heading in radians in (-pi, pi]: the best of the ``N`` simulated rotations of the
            reference, refined between steps.
        """
        import scipy.fft
        _, _, n_rot = self._require_fit()
        assert self.classes is not None
        q = np.asarray(query, dtype=np.complex128)
        r = np.asarray(reference, dtype=np.complex128)
        if q.shape != r.shape or q.shape != self.classes.shape:
            raise ValueError(
                f"orientation shapes {q.shape} and {r.shape} must be ({self.classes.size},)"
            )
        useful = self.classes > 0  # class 0 carries no phase
        freqs = self.classes[useful]
        # Classes 0 < q < N/2 stand for themselves and their conjugate class N - q.
        weights = np.where(2 * freqs == n_rot, 1.0, 2.0)
        cross = weights * q[useful] * np.conj(r[useful])
        if cross.size == 0 or not np.any(cross):
            return 0.0
        spectrum = np.zeros(n_rot, dtype=np.complex128)
        np.add.at(spectrum, freqs % n_rot, cross)
        score = scipy.fft.fft(spectrum).real  # score[i] = c(2 pi i / N)
        step = 2.0 * math.pi / n_rot
        start = step * int(np.argmax(score))
        return maximise_trig_poly(
            cross,
            freqs,
            grid=n_rot,
            newton_steps=self.params.newton_steps,
            start_rad=start,
            max_move_rad=step,
        )

    # ------------------------------------------------------------------ state

    def state(self) -> dict[str, np.ndarray]:
        """The fitted eigenspace: ``basis``, ``classes``, ``eigenvalues``, ``mean``, ``shape``."""
        rows, cols, n_rot = self._require_fit()
        assert self.basis is not None and self.classes is not None
        assert self.eigenvalues is not None and self.mean is not None
        return {
            "basis": self.basis.copy(),
            "classes": self.classes.copy(),
            "eigenvalues": self.eigenvalues.copy(),
            "mean": self.mean.copy(),
            "shape": np.array([rows, cols, n_rot], dtype=np.int64),
        }

    def load_state(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore what ``state`` returned."""
        expected = {"basis", "classes", "eigenvalues", "mean", "shape"}
        if set(arrays) != expected:
            raise ValueError(f"pca state needs keys {sorted(expected)}, got {sorted(arrays)}")
        rows, cols, n_rot = (int(v) for v in np.asarray(arrays["shape"]).reshape(3))
        basis = np.asarray(arrays["basis"], dtype=np.complex64)
        classes = np.asarray(arrays["classes"], dtype=np.int64)
        consistent = basis.ndim == 3 and basis.shape[1:] == (rows, cols // n_rot)
        if not consistent or classes.shape != basis.shape[:1]:
            raise ValueError(
                f"pca state inconsistent: basis {basis.shape}, classes {classes.shape}, "
                f"shape {(rows, cols, n_rot)}"
            )
        self.basis = basis
        self.classes = classes
        self.eigenvalues = np.asarray(arrays["eigenvalues"], dtype=np.float64)
        self.mean = np.asarray(arrays["mean"], dtype=np.complex64)
        self._shape = (rows, cols, n_rot)
