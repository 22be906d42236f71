"""Stereo photogrammetry: calibrated capture-to-mesh workflow."""

__version__ = "0.1.0"
__all__ = ["__version__"]
