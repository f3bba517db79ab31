"""appmap: appearance-based topological mapping and localization from omnidirectional cameras."""

__version__ = "0.1.0"
__all__ = ["__version__"]
