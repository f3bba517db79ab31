"""The real FFTs of localization, as ``scipy.fft`` computes them, without importing ``scipy.fft``.

``import scipy.fft`` takes about 0.3 s (its array-API layer imports numpy's testing, f2py and
masked-array packages and parses the docstrings of the functions it wraps): a sixth of
localizing 1,000 frames against a cached map, more than its transforms take. :func:`rfft` and
:func:`irfft` call the pocketfft extension ``scipy.fft`` calls
(``scipy.fft._pocketfft.pypocketfft``) with the arguments ``scipy.fft.rfft`` and
``scipy.fft.irfft`` give it for a numpy array, so their values are the same to the last bit
(``tests/test_fft.py``); ``numpy.fft`` would not do (it rounds float32 transforms otherwise).
Where the extension cannot be loaded on its own (another layout of scipy), ``scipy.fft``
itself is called.
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np

__all__ = ["fft", "rfft", "irfft", "pocketfft"]

_NAME = "scipy.fft._pocketfft.pypocketfft"
#: scipy.fft's ``norm`` -> pocketfft's normalisation of a forward transform (an inverse one
#: takes ``2 -`` it), as ``scipy.fft._pocketfft.helper._normalization``
_NORM = {None: 0, "backward": 0, "ortho": 1, "forward": 2}


@functools.cache
def pocketfft() -> ModuleType | None:
    """scipy's pocketfft extension, loaded under its own name without its packages (the same
    module object scipy.fft gets if it is imported later), or None where it is not found."""
    spec = importlib.util.find_spec("scipy")   # finds, does not import
    if spec is None or spec.origin is None:
        return None
    folder = Path(spec.origin).parent / "fft" / "_pocketfft"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = folder / f"pypocketfft{suffix}"
        if not path.is_file():
            continue
        try:
            loader = importlib.machinery.ExtensionFileLoader(_NAME, str(path))
            found = importlib.util.spec_from_file_location(_NAME, path, loader=loader)
            module = importlib.util.module_from_spec(found)
            loader.exec_module(module)
        except (ImportError, OSError):
            return None
        if all(hasattr(module, f) for f in ("r2c", "c2r")):
            return module
        return None
    return None


def _float_array(x: np.ndarray) -> np.ndarray:
    """``scipy.fft._pocketfft.helper._asfarray``: floating or complex, native byte order,
    aligned."""
    x = np.asarray(x)
    if x.dtype == np.float16:
        return np.asarray(x, np.float32)
    if x.dtype.kind not in "fc":
        return np.asarray(x, np.float64)
    return np.array(x, dtype=x.dtype.newbyteorder("="), copy=None if x.flags.aligned else True)


def rfft(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """``scipy.fft.rfft(x, axis=axis)`` (one worker, as scipy.fft by default)."""
    module = pocketfft()
    if module is None:
        import scipy.fft
        return scipy.fft.rfft(x, axis=axis)
    tmp = _float_array(x)
    if not np.isrealobj(tmp):
        raise TypeError("x must be a real sequence")
    if tmp.shape[axis] < 1:
        raise ValueError(f"invalid number of data points ({tmp.shape[axis]}) specified")
    return module.r2c(tmp, (axis,), True, 0, None, 1)


def fft(x: np.ndarray, axis: int = -1, overwrite_x: bool = False) -> np.ndarray:
    """``scipy.fft.fft(x, axis=axis, overwrite_x=overwrite_x)`` (one worker, as scipy.fft by
    default): with ``overwrite_x``, a complex ``x`` may be transformed in place."""
    module = pocketfft()
    if module is None:
        import scipy.fft
        return scipy.fft.fft(x, axis=axis, overwrite_x=overwrite_x)
    tmp = _float_array(x)
    if tmp.shape[axis] < 1:
        raise ValueError(f"invalid number of data points ({tmp.shape[axis]}) specified")
    # a copy made here may be overwritten (scipy.fft._pocketfft.helper._datacopied)
    copied = tmp is not x and (isinstance(x, np.ndarray) or not hasattr(x, "__array__")) \
        and tmp.base is None
    overwrite_x = overwrite_x or copied
    return module.c2c(tmp, (axis,), True, 0, tmp if overwrite_x and tmp.dtype.kind == "c"
                      else None, 1)


def irfft(x: np.ndarray, n: int | None = None, axis: int = -1,
          norm: str | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """``scipy.fft.irfft(x, n=n, axis=axis, norm=norm)`` (one worker, as scipy.fft by
    default); ``out`` (not one of scipy.fft's parameters): the real array of the result's
    shape and type to write it into, returned."""
    module = pocketfft()
    if module is None:
        import scipy.fft
        result = scipy.fft.irfft(x, n=n, axis=axis, norm=norm)
        if out is None:
            return result
        np.copyto(out, result)
        return out
    if norm not in _NORM:
        raise ValueError(f"Invalid norm value {norm!r}, should be \"backward\", \"ortho\" or "
                         "\"forward\"")
    tmp = _float_array(x)
    if np.isrealobj(tmp):
        tmp = tmp + 0.0j
    if n is None:
        n = (tmp.shape[axis] - 1) * 2
        if n < 1:
            raise ValueError(f"Invalid number of data points ({n}) specified")
    else:
        if n < 1:
            raise ValueError(f"invalid number of data points ({n}) specified")
        bins = n // 2 + 1
        index = [slice(None)] * tmp.ndim
        index[axis] = slice(0, min(bins, tmp.shape[axis]))
        if tmp.shape[axis] >= bins:
            tmp = tmp[tuple(index)]
        else:   # zero-padded, as scipy's _fix_shape
            shape = list(tmp.shape)
            shape[axis] = bins
            padded = np.zeros(shape, tmp.dtype)
            padded[tuple(index)] = tmp[tuple(index)]
            tmp = padded
    return module.c2r(tmp, (axis,), n, False, 2 - _NORM[norm], out, 1)
