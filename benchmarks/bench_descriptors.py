"""Throughput of the descriptors and the homomorphic filter on 56x256 panoramas, one core.

    python -m benchmarks.bench_descriptors [--count 746] [--repeat 3]

Thread counts are pinned to one before numpy is imported (``OMP_NUM_THREADS=1`` and friends),
so the numbers are single-core.  Panoramas are smooth random fields (Gaussian-filtered noise,
periodic in azimuth) with some fine texture, in [0, 1].
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np
import scipy.fft
import scipy.ndimage

from appmap.descriptors.fourier import FourierParams, FourierSignature
from appmap.descriptors.gist import GistGabor, GistParams
from appmap.descriptors.pca import PCAParams, RotationalPCA
from appmap.image.homomorphic import PRESETS, HomomorphicFilter
from tests.synthetic import smooth_panoramas

ROWS, COLS = 56, 256


def best_time(func: Callable[[], object], repeat: int) -> float:
    """Best wall time of ``repeat`` runs after one warm-up."""
    func()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return min(times)


def rfft_signature(images: np.ndarray, coefficients: int) -> tuple[np.ndarray, np.ndarray]:
    """The alternative Fourier Signature implementation (for comparison only)."""
    spectrum = scipy.fft.rfft(images, axis=2, workers=1)[..., :coefficients]
    return np.abs(spectrum).reshape(len(images), -1), spectrum


def heading_rate(descriptor, orientation: np.ndarray, pairs: int = 2000) -> float:
    """heading_rad calls per second between consecutive orientation rows."""
    n = orientation.shape[0]
    start = time.perf_counter()
    for i in range(pairs):
        descriptor.heading_rad(orientation[i % n], orientation[(i + 1) % n])
    return pairs / (time.perf_counter() - start)


def rotate(image: np.ndarray, theta_rad: float) -> np.ndarray:
    """The view after a counter-clockwise turn by ``theta_rad`` (band-limited column shift)."""
    spec = np.fft.rfft(image.astype(np.float64), axis=1)
    spec *= np.exp(1j * np.arange(spec.shape[1]) * theta_rad)
    spec[:, -1] = spec[:, -1].real * math.cos(theta_rad * image.shape[1] / 2)
    return np.fft.irfft(spec, n=image.shape[1], axis=1).astype(np.float32)


def heading_errors(descriptor, images: np.ndarray, trials: int, seed: int = 1) -> np.ndarray:
    """Absolute heading errors (degrees) for random rotations of random map panoramas."""
    rng = np.random.default_rng(seed)
    errors = []
    for index in rng.integers(0, len(images), size=trials):
        theta = rng.uniform(-math.pi, math.pi)
        batch = descriptor.describe(np.stack([images[index], rotate(images[index], theta)]))
        heading = descriptor.heading_rad(batch.orientation[1], batch.orientation[0])
        errors.append(abs(math.degrees(math.remainder(heading - theta, 2 * math.pi))))
    return np.array(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=746, help="panoramas (default 746, grid A)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    images = smooth_panoramas(args.count)
    n = len(images)
    rows: list[tuple[str, str, str]] = []

    def rate(label: str, func: Callable[[], object], batch: int = n, note: str = "") -> None:
        seconds = best_time(func, args.repeat)
        rows.append((label, f"{batch / seconds:,.0f}", note))

    for name, preset in PRESETS.items():
        filt = HomomorphicFilter(preset, (ROWS, COLS))
        rate(f"homomorphic[{name}]", lambda f=filt: f.apply(images),
             note=f"{preset.vertical.value} rows")

    fourier = FourierSignature(FourierParams(coefficients=16))
    rate("fourier K=16 (matmul)", lambda: fourier.describe(images))
    rate("fourier K=16 (rfft)", lambda: rfft_signature(images, 16), note="comparison only")
    f_batch = fourier.describe(images)
    rows.append(("fourier heading_rad", f"{heading_rate(fourier, f_batch.orientation):,.0f}",
                 "calls/s"))

    gist = GistGabor(GistParams())
    rate("gist 2x4 filters", lambda: gist.describe(images))
    g_batch = gist.describe(images[:64])
    rows.append(("gist heading_rad", f"{heading_rate(gist, g_batch.orientation):,.0f}", "calls/s"))

    pca = RotationalPCA(PCAParams(rotations=COLS, components=100))
    pca.fit(images)
    rate("pca N=256 k=100 describe", lambda: pca.describe(images))
    p_batch = pca.describe(images)
    rows.append(("pca heading_rad", f"{heading_rate(pca, p_batch.orientation):,.0f}", "calls/s"))

    print(f"\nThroughput, {ROWS}x{COLS} panoramas, one core, {n} panoramas per call")
    print(f"{'operation':<28} {'images/s':>12}  note")
    for label, value, note in rows:
        print(f"{label:<28} {value:>12}  {note}")

    print("\nHeading error (deg) on 40 random rotations of map panoramas (band-limited shifts)")
    print(f"{'descriptor':<28} {'mean':>8} {'max':>8}")
    for label, model in (("fourier K=16", fourier), ("pca N=256 k=100", pca),
                         ("gist 16 cells", gist)):
        errors = heading_errors(model, images, trials=40)
        print(f"{label:<28} {np.mean(errors):>8.3f} {np.max(errors):>8.3f}")

    print(f"\nRotational PCA build (fit) on {n} panoramas, k = 100")
    print(f"{'rotations N':>11} {'fit s':>8} {'eigenproblem':>14} {'heading err deg':>16}")
    for n_rot in (8, 16, 32, 64, 128, 256):
        model = RotationalPCA(PCAParams(rotations=n_rot, components=100))
        start = time.perf_counter()
        model.fit(images)
        seconds = time.perf_counter() - start
        dim = ROWS * COLS // n_rot
        kind = f"{n_rot // 2 + 1}x {min(dim, n)}^2" + (" Gram" if n < dim else "")
        errors = heading_errors(model, images, trials=20)
        print(f"{n_rot:>11} {seconds:>8.2f} {kind:>14} {np.mean(errors):>7.3f} "
              f"(max {np.max(errors):.2f})")


if __name__ == "__main__":
    main()
