"""spodify.device.resolve_device: the one reading of a device setting ("auto", None or a torch name)."""

from __future__ import annotations

import pytest
import torch

from spodify.device import resolve_device


@pytest.mark.parametrize("setting", ["auto", None])
def test_auto_and_none_pick_cuda_when_there_is_one(setting, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device(setting) == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device(setting) == torch.device("cuda")


def test_a_named_device_is_taken_as_given():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(torch.device("cuda", 1)) == torch.device("cuda", 1)
    assert resolve_device("meta").type == "meta"
