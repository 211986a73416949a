"""The two value types that flow through icm3d: :class:`Scan` (what a file holds) and
:class:`Segmentation` (what the method returns for it).

Layouts (N = number of points, always in the order of the source file):

- ``xyz``: ``(N, 3)`` float32 or float64, metres. Kept in the source's precision; processing code
  calls :meth:`Scan.local_xyz` to work in float32 relative to :attr:`Scan.origin`.
- ``rgb``: ``(N, 3)`` uint8 or ``None``.
- ``rgb_stored``: ``(N, 3)`` the colours as the file stored them where ``rgb`` cannot hold them
  exactly (16-bit, as LAS and many PLY files keep them; 0-1 floats), so writers give them back
  as they were; ``None`` otherwise (and whenever ``rgb`` is ``None``).
- ``semantic``: ``(N,)`` int32 class index, ``-1`` = unknown/ignored, or ``None``.
- ``instance``: ``(N,)`` int32, ``0`` = no instance, ``1..K``, or ``None``.
- ``extra``: any other per-point fields, name -> ``(N,)`` or ``(N, k)`` array, carried through untouched.
- ``field_sources``: for ``rgb``/``semantic``/``instance``, the name the source file used.
- ``units``: ``(name, metres per unit)`` of the coordinates where the file declares them (a LAS
  file's coordinate system: ``("metre", 1.0)``, ``("US survey foot", 0.3048006...)``), else ``None``.
- ``organised``: ``(width, height)`` of an organised cloud (a depth camera's image: PCD's WIDTH x
  HEIGHT, an ``(H, W, k)`` array), its points row by row; ``None`` for an unorganised one.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np


@dataclass
class Scan:
    xyz: np.ndarray
    rgb: np.ndarray | None = None
    semantic: np.ndarray | None = None
    instance: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    source: Path | None = None
    class_names: list[str] | None = None
    # Where rgb/semantic/instance came from in the source file ("instance" -> "objectId"), so a
    # writer can give the fields back their original names.
    field_sources: dict[str, str] = field(default_factory=dict)
    organised: tuple[int, int] | None = None
    units: tuple[str, float] | None = None
    rgb_stored: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.xyz)
        if self.xyz.ndim != 2 or self.xyz.shape[1] != 3:
            raise ValueError(f"xyz must be (N, 3), got {self.xyz.shape}")
        if self.organised is not None and self.organised[0] * self.organised[1] != n:
            raise ValueError(f"an organised {self.organised[0]} x {self.organised[1]} cloud of {n} points")
        for name, arr in self.arrays().items():
            if len(arr) != n:
                raise ValueError(f"field {name!r} has {len(arr)} values for {n} points")

    @property
    def num_points(self) -> int:
        return len(self.xyz)

    def arrays(self) -> dict[str, np.ndarray]:
        """Every per-point array other than xyz, by name."""
        out: dict[str, np.ndarray] = {}
        if self.rgb is not None:
            out["rgb"] = self.rgb
        if self.rgb_stored is not None:
            out["rgb_stored"] = self.rgb_stored
        if self.semantic is not None:
            out["semantic"] = self.semantic
        if self.instance is not None:
            out["instance"] = self.instance
        out.update(self.extra)
        return out

    def finite_mask(self) -> np.ndarray:
        """True for points whose three coordinates are finite."""
        return np.isfinite(self.xyz).all(axis=1)

    @property
    def origin(self) -> np.ndarray:
        """A float64 reference point (the minimum corner of the finite points), so that
        ``xyz - origin`` fits float32 without losing precision even for georeferenced data."""
        mask = self.finite_mask()
        if not mask.any():
            return np.zeros(3, dtype=np.float64)
        return (self.xyz if mask.all() else self.xyz[mask]).min(axis=0).astype(np.float64)

    def local_xyz(self) -> np.ndarray:
        """Coordinates relative to :attr:`origin` as float32 (non-finite rows stay non-finite).
        float32 coordinates are subtracted in float32 (correctly rounded, like the float64
        difference rounded to float32; no float64 copy of a large scan), others in float64."""
        origin = self.origin
        if self.xyz.dtype == np.float32:
            return self.xyz - origin.astype(np.float32)
        return (self.xyz.astype(np.float64) - origin).astype(np.float32)

    def subset(self, index: np.ndarray) -> "Scan":
        """The scan restricted to ``index`` (boolean mask or integer indices), fields kept."""
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return replace(
            self,
            xyz=self.xyz[index],
            rgb=pick(self.rgb),
            rgb_stored=_stored_subset(pick(self.rgb_stored)),
            semantic=pick(self.semantic),
            instance=pick(self.instance),
            extra={k: v[index] for k, v in self.extra.items()},
            organised=None,
        )


def _stored_subset(stored: np.ndarray | None) -> np.ndarray | None:
    """A subset's stored colours, unless they are integers that all fit 8 bits: read back, those
    would pass for 8-bit colours (256 times too bright), so the subset keeps ``rgb`` alone."""
    if stored is not None and stored.dtype.kind in "iu" and (not stored.size or stored.max() <= 255):
        return None
    return stored


@dataclass(frozen=True)
class InstanceInfo:
    """One object found in a scan."""

    id: int
    class_id: int
    score: float
    num_points: int


@dataclass
class Segmentation:
    """Per-point result of segmenting a scan, in the scan's point order.

    ``instance`` (N,) int32 (0 = none), ``semantic`` (N,) int32 (-1 = unknown), ``score`` (N,)
    float32 (the confidence of the point's instance, 0 where none), plus the instance table.
    """

    instance: np.ndarray
    semantic: np.ndarray
    score: np.ndarray
    instances: list[InstanceInfo] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = len(self.instance)
        if len(self.semantic) != n or len(self.score) != n:
            raise ValueError("instance, semantic and score must have one value per point")
