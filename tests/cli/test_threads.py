"""Torch threads: ``--threads`` wins; inference commands default to one thread, others to torch's."""

from __future__ import annotations

import torch

from icm3d_cli.cli import console


def test_threads_option_then_the_command_default(monkeypatch):
    before = torch.get_num_threads()
    try:
        monkeypatch.setattr(console.settings, "threads", None)
        torch.set_num_threads(2)
        console.configure_torch()  # train / export: torch's own setting stays
        assert torch.get_num_threads() == 2
        console.configure_torch(default=console.INFERENCE_THREADS)  # segment / evaluate
        assert torch.get_num_threads() == 1
        monkeypatch.setattr(console.settings, "threads", 2)  # --threads 2
        console.configure_torch(default=console.INFERENCE_THREADS)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
