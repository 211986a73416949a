"""Smooth random fields over space (numpy): the shared ingredient of the lighting augmentation
(:func:`.blocks.random_shading`) and of partial synthetic scans (:mod:`.synthetic`)."""

from __future__ import annotations

import numpy as np


def plane_wave_field(points: np.ndarray, rng: np.random.Generator, periods: tuple[float, float] = (0.5, 3.0),
                     waves: int = 4) -> np.ndarray:
    """``(N,)`` float64 with mean 0 and variance 1 over random phases: a sum of ``waves`` plane
    waves ``sin(d . p * 2 pi / T + phase)`` over ``points (N, D)``, each with a random unit
    direction ``d`` in D dimensions, a period ``T`` drawn from ``periods`` (metres) and a random
    phase. Smooth: it changes by at most ``2 pi |step| / T_min * sqrt(2 * waves)`` over a step."""
    points = np.asarray(points, np.float64)
    direction = rng.normal(size=(points.shape[1], waves))
    direction /= np.linalg.norm(direction, axis=0, keepdims=True)
    w = direction * (2 * np.pi / rng.uniform(*periods, waves))
    phase = rng.uniform(0, 2 * np.pi, waves)
    return np.sin(points @ w + phase).sum(axis=1) / np.sqrt(waves / 2)
