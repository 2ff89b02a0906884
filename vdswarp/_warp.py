"""Quiet, once-only Warp initialisation and device selection shared by the whole package."""

from __future__ import annotations

import os
import warnings

import warp as wp

_initialised = False


def init() -> None:
    """Initialise Warp quietly (no banner, no CUDA-driver warning on CPU-only machines)."""
    global _initialised
    if _initialised:
        return
    wp.config.quiet = True  # Warp < 1.10
    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = wp.LOG_WARNING  # Warp >= 1.10: no init banner
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # the native CUDA-driver warning goes to stderr (fd 2); silence it during init only
        fd = os.dup(2)
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)
            os.close(devnull)
            wp.init()
        finally:
            os.dup2(fd, 2)
            os.close(fd)
    _initialised = True


def resolve_device(device: str | None = None) -> str:
    """Return a Warp device name: ``device`` if given, else ``cuda:0`` when present, else ``cpu``.

    Raises:
        ValueError: if ``device`` names a device Warp does not have.
    """
    init()
    names = [d.alias for d in wp.get_devices()]
    if device in (None, "", "auto"):
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    if device == "cuda":
        device = "cuda:0"
    if device not in names:
        raise ValueError(f"device {device!r} is not available (available: {', '.join(names)})")
    return device
