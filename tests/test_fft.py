"""appmap.fft: scipy.fft's real transforms to the last bit, without importing scipy.fft."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import scipy.fft

from appmap import fft
from tests.conftest import ROOT


def test_the_extension_is_loaded_on_its_own():
    # the fast path is the one in use here (not the fallback to scipy.fft), and importing
    # what localization needs imports no scipy
    assert fft.pocketfft() is not None
    code = ("import sys, numpy as np; import appmap.localize.localizer; from appmap import fft; "
            "fft.irfft(fft.rfft(np.ones((2, 8), np.float32)), n=8); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int16])
@pytest.mark.parametrize("shape, axis", [((5, 56, 256), 2), ((3, 7), 0), ((9,), -1)])
def test_rfft_is_scipy_fft_rfft(dtype, shape, axis):
    x = (np.random.default_rng(1).standard_normal(shape) * 100).astype(dtype)
    got, want = fft.rfft(x, axis=axis), scipy.fft.rfft(x, axis=axis)
    assert got.dtype == want.dtype and np.array_equal(got, want)


@pytest.mark.parametrize("dtype", [np.complex64, np.complex128, np.float32])
@pytest.mark.parametrize("n", [None, 512, 2048, 7, 300])
@pytest.mark.parametrize("norm", [None, "backward", "ortho", "forward"])
def test_irfft_is_scipy_fft_irfft(dtype, n, norm):
    rng = np.random.default_rng(2)
    x = rng.standard_normal((40, 257)) + (0 if dtype == np.float32 else 1j) * rng.standard_normal(
        (40, 257))
    x = x.astype(dtype)
    got, want = fft.irfft(x, n=n, axis=1, norm=norm), scipy.fft.irfft(x, n=n, axis=1, norm=norm)
    assert got.dtype == want.dtype and np.array_equal(got, want)


def test_irfft_refuses_what_scipy_fft_refuses():
    with pytest.raises(ValueError):
        fft.irfft(np.ones(5, np.complex64), norm="sideways")
    with pytest.raises(ValueError):
        fft.irfft(np.ones(5, np.complex64), n=0)
    with pytest.raises(TypeError):
        fft.rfft(np.ones(5, np.complex64))


@pytest.mark.parametrize("dtype", [np.complex64, np.complex128, np.float32, np.float64])
@pytest.mark.parametrize("shape, axis", [((3, 32, 63), 1), ((40, 257), 1), ((7,), -1)])
def test_fft_is_scipy_fft_fft(dtype, shape, axis):
    rng = np.random.default_rng(3)
    x = rng.standard_normal(shape) + (0 if dtype in (np.float32, np.float64) else 1j) * \
        rng.standard_normal(shape)
    x = x.astype(dtype)
    want = scipy.fft.fft(x, axis=axis)
    got = fft.fft(x, axis=axis)
    assert got.dtype == want.dtype and np.array_equal(got, want)
    kept = x.copy()
    assert np.array_equal(fft.fft(x, axis=axis, overwrite_x=True), want)
    if dtype == np.float64:      # a real input is not overwritten (the transform is a copy)
        assert np.array_equal(x, kept)
