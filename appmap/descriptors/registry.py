"""Descriptors by name, so that ``--descriptor gist`` and config files can find them."""

from __future__ import annotations

from typing import Any

from appmap.descriptors.base import Descriptor
from appmap.descriptors.fourier import FourierParams, FourierSignature
from appmap.descriptors.gist import GistGabor, GistParams
from appmap.descriptors.pca import PCAParams, RotationalPCA
from appmap.errors import ConfigError
from appmap.params import from_mapping

__all__ = ["DESCRIPTORS", "make_descriptor", "descriptor_params"]

#: name -> (frozen params dataclass, descriptor class taking an instance of it).
DESCRIPTORS: dict[str, tuple[type, type]] = {
    "fourier": (FourierParams, FourierSignature),
    "pca": (PCAParams, RotationalPCA),
    "gist": (GistParams, GistGabor),
}


def descriptor_params(name: str, params: dict[str, Any] | None = None) -> Any:
    """The params dataclass of descriptor ``name`` built from ``params``.

    Raises
    ------
    ConfigError
        For an unknown name (listing the valid ones) or unknown keys (listing the valid keys).
    """
    if name not in DESCRIPTORS:
        raise ConfigError(
            f"unknown descriptor {name!r}; valid descriptors are {sorted(DESCRIPTORS)}")
    params_class, _ = DESCRIPTORS[name]
    return from_mapping(params_class, params, f"{name} descriptor parameters")


def make_descriptor(name: str, params: dict[str, Any] | None = None) -> Descriptor:
    """Build descriptor ``name`` (``"fourier"``, ``"pca"`` or ``"gist"``) from a params mapping.

    Parameters
    ----------
    name : str
    params : dict or None
        Keys of that descriptor's params dataclass; None or empty for the defaults.

    Returns
    -------
    Descriptor

    Raises
    ------
    ConfigError
        For an unknown name or unknown keys, saying which are valid.
    """
    built = descriptor_params(name, params)
    _, descriptor_class = DESCRIPTORS[name]
    return descriptor_class(built)
