"""Shared fixtures: small random scans made at test time (no data files in the repo)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from icm3d_cli.scan import Scan

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def make_scan(n: int = 200, seed: int = 0, dtype=np.float32, labels: bool = True, extra: bool = True) -> Scan:
    rng = np.random.default_rng(seed)
    xyz = (rng.random((n, 3)) * [8.0, 6.0, 3.0]).astype(dtype)
    return Scan(
        xyz=xyz,
        rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8),
        instance=rng.integers(0, 12, n).astype(np.int32) if labels else None,
        semantic=rng.integers(-1, 20, n).astype(np.int32) if labels else None,
        extra={"intensity": rng.random(n).astype(np.float32), "ring": rng.integers(0, 64, n).astype(np.uint16)} if extra else {},
    )


@pytest.fixture
def scan() -> Scan:
    return make_scan()
