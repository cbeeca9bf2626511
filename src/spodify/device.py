"""Which torch device a setting names: the one helper the torch layers (metrics, diffusion) share."""

from __future__ import annotations

import torch


def resolve_device(device: str | torch.device | None = "auto") -> torch.device:
    """"auto" or None: CUDA when available, else the CPU; anything else: torch.device(device)."""
    if device is None or (isinstance(device, str) and device == "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


__all__ = ["resolve_device"]
