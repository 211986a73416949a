"""Blocks: the pieces of a scan the network sees, for training (random columns, augmented) and
for inference (a tiling that covers every point).

Layouts (N = ``BlockConfig.num_points``, C = ``BlockConfig.num_features``):

- A block is a vertical column of ``block_size x block_size`` metres (full height). Its
  ``centre`` is in the scan-local frame (``Scan.local_xyz()``: metres from the scan's minimum
  corner): x, y at the column's centre, z at the middle of its points' height range
  (``z_centre="block"``) or 0, the scan's lowest point (``z_centre="floor"``).
- ``xyz (N, 3) float32``: block-local coordinates, point minus ``centre``.
- ``features (N, C) float32``, in this order: block-local x, y, z (the same as ``xyz``); r, g, b
  / 255 if ``use_rgb`` (0.5 where the scan has no colours); scan-local x, y, z divided by the
  scan's extent (max - min per axis, at least 0.1 m) if ``use_normalized_xyz``; the point's
  surface normal nx, ny, nz (:mod:`.normals`: estimated, oriented up or into the room, rotated
  and flipped with the block by augmentation) if ``use_normals``; the position
  within the block's own bounding box (min to max of its xyz per axis, mapped to [-1, 1]) if
  ``use_grid_xyz``: the frame the cube grid of ICM-3D divides (model.grid), so a point's cube
  along each axis is a simple function of it, whatever the block's extent or rotation.
- ``indices (N,) int64``: the scan point behind each row. A block that holds fewer than N points
  is padded by repeating its own points: rows ``0 .. num_valid - 1`` are distinct points, row
  ``j >= num_valid`` repeats row ``j % num_valid``. Predictions for padding rows are copies and
  are dropped when results go back to the scan (or, equivalently, written to the same point).
- Inference (:func:`tile`): windows start at the scan's minimum x, y every ``stride`` metres and
  the last ones reach past its maximum, so every finite point lies in at least one window (with
  stride 0.5 and size 1.0, in up to four). A window with more than N points is split into
  ``ceil(n / N)`` samples, each a random interleaved share of the window, so each point of the
  window appears in exactly one of them. All samples of a window share its centre. Points with
  non-finite coordinates are in no block (``Tiling.uncovered``).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from icm3d_cli.data.fields import plane_wave_field
from icm3d_cli.data.normals import estimate_normals, rotate_normals
from icm3d_cli.scan import Scan

MIN_EXTENT = 0.1
NO_COLOUR = 0.5
GRID_MIN_SPAN = 1e-3  # metres: a flat block's axis maps to -1 instead of dividing by zero


def _from_dict(cls: type, data: Mapping[str, object]) -> object:
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown {cls.__name__} settings: {', '.join(sorted(unknown))}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return cls(**values)


@dataclass(frozen=True)
class BlockConfig:
    """Block and feature settings; part of a model's config, so inference cuts blocks exactly as
    training did. ``voxel_size`` is for inference only: ``segment`` thins a scan to one point per
    cube of that edge before tiling (0 keeps every point); training samples raw scans."""

    block_size: float = 1.0
    stride: float = 0.5
    num_points: int = 4096
    use_rgb: bool = True
    use_normalized_xyz: bool = True
    use_grid_xyz: bool = False
    use_normals: bool = False
    z_centre: str = "block"
    voxel_size: float = 0.04

    def __post_init__(self) -> None:
        if not self.block_size > 0 or not 0 < self.stride <= self.block_size:
            raise ValueError(f"need 0 < stride <= block_size, got stride {self.stride}, block_size {self.block_size}")
        if self.num_points < 1:
            raise ValueError(f"num_points must be >= 1, got {self.num_points}")
        if not self.voxel_size >= 0:
            raise ValueError(f"voxel_size must be >= 0, got {self.voxel_size}")
        if self.z_centre not in ("block", "floor"):
            raise ValueError(f"z_centre must be 'block' or 'floor', got {self.z_centre!r}")

    @property
    def feature_names(self) -> tuple[str, ...]:
        names = ("x", "y", "z")
        if self.use_rgb:
            names += ("r", "g", "b")
        if self.use_normalized_xyz:
            names += ("x_norm", "y_norm", "z_norm")
        if self.use_normals:
            names += ("nx", "ny", "nz")
        if self.use_grid_xyz:
            names += ("x_grid", "y_grid", "z_grid")
        return names

    @property
    def num_features(self) -> int:
        return len(self.feature_names)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> "BlockConfig":
        return _from_dict(cls, data)  # type: ignore[return-value]


@dataclass(frozen=True)
class AugmentConfig:
    """Training-time augmentation of blocks. ``scale``: range of an isotropic scale factor;
    ``colour_jitter``: sigma of Gaussian noise on rgb/255; ``dropout``: up to this fraction of a
    block's rows is replaced by copies of other rows; ``voxel``: range of a voxel edge (metres) to
    which each training column is thinned first (one random point per cube; ``(0, 0)``: off), so
    the network also learns from columns as sparse as the ones inference sees after its own
    thinning (``BlockConfig.voxel_size``) or in sparse scans, instead of only from full dense
    4096-point columns. ``colour_field``: the probability that a block of a coloured scan gets
    the colours of :func:`random_colour_field` instead of its own, so that colour cannot always
    tell its objects apart (synthetic rooms paint each object in one colour, a shortcut a model
    otherwise learns instead of shapes); 0 draws nothing from the generator. ``brightness``:
    range of one gain on all of a block's colours, and ``white_balance``: per-channel gains drawn
    from ``[1 - w, 1 + w]`` on top (real scans are darker and tinted unlike the synthetic rooms'
    even lighting: the ScanNet validation scans' walls average 0.37 of full scale, the synthetic
    rooms' 0.74, as ``bench/stuff_diagnosis.py`` prints); the
    defaults (``(1, 1)`` and 0) draw nothing. ``shading``: the spread (standard deviation of the
    log gain) of :func:`random_shading`, a brightness that varies smoothly over a block's points,
    for the uneven lighting and exposure of fused RGB-D scans (the brightness of a ScanNet
    validation wall varies by 56 % of its mean within the wall, of a synthetic room's wall by 7 %,
    as ``bench/stuff_diagnosis.py`` prints); 0 draws nothing."""

    rotate_z: bool = True
    flip: bool = True
    scale: tuple[float, float] = (0.9, 1.1)
    colour_jitter: float = 0.05
    dropout: float = 0.2
    voxel: tuple[float, float] = (0.0, 0.0)
    colour_field: float = 0.0
    brightness: tuple[float, float] = (1.0, 1.0)
    white_balance: float = 0.0
    shading: float = 0.0

    def __post_init__(self) -> None:
        if len(self.brightness) != 2 or not 0 < self.brightness[0] <= self.brightness[1]:
            raise ValueError(f"brightness must be a range [low, high] with 0 < low <= high, got {list(self.brightness)}")
        if not 0 <= self.white_balance < 1:
            raise ValueError(f"white_balance must be in [0, 1), got {self.white_balance}")
        if len(self.voxel) != 2 or not 0 <= self.voxel[0] <= self.voxel[1]:
            raise ValueError(f"voxel must be a range [low, high] with 0 <= low <= high, got {list(self.voxel)}")
        if not 0 <= self.shading <= 2:
            raise ValueError(f"shading must be in [0, 2] (the spread of a log gain), got {self.shading}")
        if not 0 <= self.colour_field <= 1:
            raise ValueError(f"colour_field must be a probability in [0, 1], got {self.colour_field}")

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["scale"] = list(self.scale)
        d["voxel"] = list(self.voxel)
        d["brightness"] = list(self.brightness)
        return d

    @property
    def recolours(self) -> bool:
        """Whether blocks get a brightness / white-balance gain."""
        return tuple(self.brightness) != (1.0, 1.0) or self.white_balance > 0

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> "AugmentConfig":
        return _from_dict(cls, data)  # type: ignore[return-value]


def random_colour_field(xyz: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colours ``(N, 3)`` in [0, 1] that vary smoothly over space and know nothing of objects:
    channel ``c`` is ``0.5 + 0.5 sin(xyz . w_c + phase_c)`` with a random direction, a period of
    0.3-1.5 m and a random phase, so colour edges cross objects and neighbours share colours."""
    direction = rng.normal(size=(3, 3))
    direction /= np.linalg.norm(direction, axis=0, keepdims=True)
    w = direction * (2 * np.pi / rng.uniform(0.3, 1.5, 3))
    phase = rng.uniform(0, 2 * np.pi, 3)
    return (0.5 + 0.5 * np.sin(np.asarray(xyz, np.float64) @ w + phase)).astype(np.float32)


def random_shading(xyz: np.ndarray, spread: float, rng: np.random.Generator) -> np.ndarray:
    """Gains ``(N, 1)`` > 0 that vary smoothly over space: ``exp(spread * s(x))`` with ``s`` a
    :func:`.fields.plane_wave_field` (4 waves of period 0.5-3 m, unit variance), so that a block's
    brightness drifts across and between its surfaces as it does under real lighting, with no
    regard for where objects meet."""
    return np.exp(spread * plane_wave_field(xyz, rng, (0.5, 3.0), 4))[:, None].astype(np.float32)


NO_AUGMENT = AugmentConfig(rotate_z=False, flip=False, scale=(1.0, 1.0), colour_jitter=0.0, dropout=0.0, voxel=(0.0, 0.0))


@dataclass
class Block:
    """One network input (see the module docstring); labels where the scan has them."""

    indices: np.ndarray
    xyz: np.ndarray
    features: np.ndarray
    centre: np.ndarray
    num_valid: int
    semantic: np.ndarray | None = None
    instance: np.ndarray | None = None


@dataclass
class PreparedScan:
    """What blocks are cut from: scan-local float32 coordinates, rgb/255, the extent, and the
    estimated normals ``(N, 3) float32`` where the block config asks for them."""

    xyz: np.ndarray
    rgb: np.ndarray | None
    extent: np.ndarray
    finite: np.ndarray
    semantic: np.ndarray | None = None
    instance: np.ndarray | None = None
    normals: np.ndarray | None = None

    @classmethod
    def from_scan(cls, scan: Scan, normals: bool = False) -> "PreparedScan":
        finite = scan.finite_mask()
        xyz = scan.local_xyz()
        extent = xyz[finite].max(axis=0) - xyz[finite].min(axis=0) if finite.any() else np.zeros(3, np.float32)
        rgb = None if scan.rgb is None else scan.rgb.astype(np.float32) / 255.0
        prep = cls(xyz, rgb, np.maximum(extent.astype(np.float64), MIN_EXTENT), finite, scan.semantic, scan.instance)
        return prep.with_normals() if normals else prep

    def with_normals(self) -> "PreparedScan":
        """This scan with its normals estimated (itself when it has them)."""
        if self.normals is not None:
            return self
        return replace(self, normals=estimate_normals(self.xyz, self.finite))


def prepare(scan: Scan | PreparedScan, config: BlockConfig) -> PreparedScan:
    """``scan`` ready for blocks of ``config``: prepared, with normals if the config reads them."""
    prep = scan if isinstance(scan, PreparedScan) else PreparedScan.from_scan(scan)
    return prep.with_normals() if config.use_normals else prep


def block_features(prep: PreparedScan, indices: np.ndarray, local: np.ndarray, absolute: np.ndarray, config: BlockConfig,
                   rgb: np.ndarray | None = None, normals: np.ndarray | None = None) -> np.ndarray:
    """Features ``(..., C)`` of rows ``indices`` (any shape) with block-local coordinates ``local``
    and scan-local positions ``absolute``; ``rgb`` and ``normals`` override the scan's colours and
    normals (augmentation)."""
    parts = [local.astype(np.float32)]
    if config.use_rgb:
        if rgb is None:
            rgb = prep.rgb[indices] if prep.rgb is not None else np.full(indices.shape + (3,), NO_COLOUR, np.float32)
        parts.append(rgb.astype(np.float32))
    if config.use_normalized_xyz:
        parts.append((absolute / prep.extent).astype(np.float32))
    if config.use_normals:
        if normals is None:
            if prep.normals is None:
                raise ValueError("the block config reads normals but the scan was prepared without them (blocks.prepare)")
            normals = prep.normals[indices]
        parts.append(normals.astype(np.float32))
    if config.use_grid_xyz:
        parts.append(grid_coordinates(local))
    return np.concatenate(parts, axis=-1)


def grid_coordinates(local: np.ndarray) -> np.ndarray:
    """``local (..., N, 3)`` mapped per block to ``[-1, 1]`` between its points' min and max per
    axis (computed on the float32 coordinates the network and the cube grid see)."""
    xyz = np.asarray(local, dtype=np.float32)
    lo = xyz.min(axis=-2, keepdims=True)
    span = np.maximum(xyz.max(axis=-2, keepdims=True) - lo, np.float32(GRID_MIN_SPAN))
    return (2.0 * (xyz - lo) / span - 1.0).astype(np.float32)


# --- inference tiling ----------------------------------------------------------------------


def _axis_windows(u: np.ndarray, ratio: float) -> tuple[int, list[tuple[np.ndarray, np.ndarray]]]:
    """Windows along one axis, in stride units: window i spans ``[i, i + ratio)``. Returns the
    number of windows and, per offset, (window index, valid mask) for every point."""
    umax = float(u.max()) if len(u) else 0.0
    count = 1 if umax < ratio else int(np.floor(umax - ratio)) + 2
    top = np.minimum(np.floor(u).astype(np.int64), count - 1)
    out = []
    for k in range(int(np.ceil(ratio))):  # i > u - ratio  =>  k = floor(u) - i < ceil(ratio)
        i = top - k
        out.append((i, (i >= 0) & (u - i < ratio)))
    return count, out


@dataclass
class Tiling:
    """All inference samples of one scan (see the module docstring).

    ``num_valid (S,)``, ``window (S,)`` (samples of one window share an id), ``centres (S, 3)
    float64`` (scan-local frame), ``uncovered`` (non-finite points). The samples' point indices
    ``(S, N)`` are drawn on demand (:meth:`rows`; :attr:`indices` for all at once): row ``j`` of
    sample ``s`` is ``order[base[s] + (j % num_valid[s]) * step[s]]``, ``order`` the points of
    every window, window by window. Held whole, they took ``S x N x 8`` bytes: 1.6 GB for a
    120 m x 100 m tile.
    """

    prep: PreparedScan
    config: BlockConfig
    order: np.ndarray
    base: np.ndarray
    step: np.ndarray
    num_valid: np.ndarray
    window: np.ndarray
    centres: np.ndarray
    uncovered: np.ndarray

    def __len__(self) -> int:
        return len(self.num_valid)

    def rows(self, start: int, stop: int, rows: int | None = None) -> np.ndarray:
        """``(stop - start, R) int64``: the point indices of samples ``start .. stop - 1``, their
        first ``R = rows`` rows (all ``N`` by default); padding repeats a sample's points."""
        r = self.config.num_points if rows is None else rows
        valid = self.num_valid[start:stop, None]
        cols = np.arange(r, dtype=self.base.dtype)[None, :] % valid.astype(self.base.dtype)
        cols *= self.step[start:stop, None]
        cols += self.base[start:stop, None]
        return self.order[cols]

    @property
    def indices(self) -> np.ndarray:
        """``(S, N) int64``: every sample's point indices (for small scans and tests)."""
        return self.rows(0, len(self))

    def valid_mask(self) -> np.ndarray:
        """``(S, N)`` True on the rows that are not padding."""
        return np.arange(self.config.num_points)[None, :] < self.num_valid[:, None]

    def batch(self, start: int, stop: int, rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``xyz (B, R, 3)`` and ``features (B, R, C)`` float32 of samples ``start .. stop - 1``:
        their first ``R = rows`` rows (all ``N`` by default)."""
        idx = self.rows(start, stop, rows)
        absolute = self.prep.xyz[idx].astype(np.float64)
        local = absolute - self.centres[start:stop, None, :]
        return local.astype(np.float32), block_features(self.prep, idx, local, absolute, self.config)

    def batches(self, batch_size: int) -> Iterator[tuple[slice, np.ndarray, np.ndarray]]:
        for start in range(0, len(self), batch_size):
            stop = min(start + batch_size, len(self))
            yield (slice(start, stop), *self.batch(start, stop))

    def block(self, i: int) -> Block:
        xyz, features = self.batch(i, i + 1)
        idx = self.rows(i, i + 1)[0]
        pick = lambda a: None if a is None else a[idx]  # noqa: E731
        return Block(idx, xyz[0], features[0], self.centres[i], int(self.num_valid[i]), pick(self.prep.semantic), pick(self.prep.instance))


def tile(scan: Scan | PreparedScan, config: BlockConfig = BlockConfig(), seed: int = 0) -> Tiling:
    """Cut the whole scan into inference samples; vectorised (one sort of (point, window) pairs)."""
    prep = prepare(scan, config)
    n_pts = config.num_points
    finite_idx = np.flatnonzero(prep.finite)
    xyz = prep.xyz[finite_idx].astype(np.float64)
    if len(finite_idx) == 0:
        none = np.zeros(0, np.int64)
        return Tiling(prep, config, none, none, none, none, none, np.zeros((0, 3)), np.flatnonzero(~prep.finite))
    # a random order of the points makes every run of one window's pairs a random sample of it
    perm = np.random.default_rng(seed).permutation(len(finite_idx))
    finite_idx, xyz = finite_idx[perm], xyz[perm]
    lo = xyz[:, :2].min(axis=0)
    ratio = config.block_size / config.stride
    nx, offs_x = _axis_windows((xyz[:, 0] - lo[0]) / config.stride, ratio)
    ny, offs_y = _axis_windows((xyz[:, 1] - lo[1]) / config.stride, ratio)
    pts, wins = [], []
    for ix, okx in offs_x:
        for iy, oky in offs_y:
            ok = np.flatnonzero(okx & oky)
            pts.append(ok)
            wins.append(ix[ok] * ny + iy[ok])
    point = np.concatenate(pts)
    win = np.concatenate(wins)
    # stable sort by window id (radix sort when the ids fit 16 bits)
    order = np.argsort(win.astype(np.uint16 if nx * ny <= 1 << 16 else np.int64), kind="stable")
    per_window = np.bincount(win, minlength=nx * ny)
    win_ids = np.flatnonzero(per_window)
    counts = per_window[win_ids]
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    if config.z_centre == "block":
        zmin = np.full(nx * ny, np.inf)
        zmax = np.full(nx * ny, -np.inf)
        z = xyz[point, 2]
        np.minimum.at(zmin, win, z)
        np.maximum.at(zmax, win, z)
    point = point[order]
    splits = -(-counts // n_pts)  # samples per window
    # sample s takes the window's pairs chunk, chunk + k, chunk + 2k, ... (k = splits)
    itype = np.int32 if len(point) < 2**31 - 1 else np.int64  # halves the work on (S, N) arrays
    sample_win = np.repeat(np.arange(len(starts)), splits)
    chunk = (np.arange(len(sample_win)) - np.repeat(np.r_[0, np.cumsum(splits)[:-1]], splits)).astype(itype)
    c, k = counts[sample_win].astype(itype), splits[sample_win].astype(itype)
    num_valid = c // k + (chunk < c % k).astype(itype)
    base = starts[sample_win].astype(itype) + chunk

    wx, wy = win_ids // ny, win_ids % ny
    centres = np.empty((len(starts), 3))
    centres[:, 0] = lo[0] + wx * config.stride + config.block_size / 2
    centres[:, 1] = lo[1] + wy * config.stride + config.block_size / 2
    if config.z_centre == "block":
        centres[:, 2] = (zmin[win_ids] + zmax[win_ids]) / 2
    else:
        centres[:, 2] = 0.0
    return Tiling(prep, config, finite_idx[point].astype(np.int64), base, k, num_valid.astype(np.int64),
                  win_ids[sample_win], centres[sample_win], np.flatnonzero(~prep.finite))


# --- training sampler ------------------------------------------------------------------------


class BlockSampler:
    """Random training blocks of one scan: a column around a random point, ``num_points`` rows
    drawn from it (repeating rows when it has fewer), then augmentation."""

    def __init__(self, scan: Scan | PreparedScan, config: BlockConfig = BlockConfig(), augment: AugmentConfig = AugmentConfig(), min_points: int = 256) -> None:
        self.prep = prepare(scan, config)
        self.config, self.augment, self.min_points = config, augment, min_points
        finite = np.flatnonzero(self.prep.finite)
        if len(finite) == 0:
            raise ValueError("the scan has no finite points to sample blocks from")
        self._order = finite[np.argsort(self.prep.xyz[finite, 0], kind="stable")]
        self._xs = self.prep.xyz[self._order, 0]

    def _column(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        half = self.config.block_size / 2
        best = (np.zeros(0, np.int64), np.zeros(2))
        for _ in range(10):
            cx, cy = self.prep.xyz[self._order[rng.integers(len(self._order))], :2]
            a = int(np.searchsorted(self._xs, cx - half, side="left"))
            b = int(np.searchsorted(self._xs, cx + half, side="right"))
            slab = self._order[a:b]
            members = slab[np.abs(self.prep.xyz[slab, 1] - cy) <= half]
            if len(members) > len(best[0]):
                best = (members, np.array([cx, cy], np.float64))
            if len(members) >= self.min_points:
                break
        return best

    def _thin(self, members: np.ndarray, voxel: float, rng: np.random.Generator) -> np.ndarray:
        """One random point of ``members`` per cube of edge ``voxel`` (a random grid offset)."""
        if voxel <= 0 or len(members) < 2:
            return members
        shuffled = members[rng.permutation(len(members))]
        cells = np.floor(self.prep.xyz[shuffled].astype(np.float64) / voxel + rng.random(3)).astype(np.int64)
        cells -= cells.min(axis=0)
        dims = cells.max(axis=0) + 1
        _, first = np.unique((cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2], return_index=True)
        return shuffled[np.sort(first)]

    def sample(self, rng: np.random.Generator) -> Block:
        """One augmented block. ``num_valid`` counts the distinct column points drawn; dropout
        then overwrites random rows with copies of others, so rows may repeat before it too."""
        members, centre_xy = self._column(rng)
        n_pts, aug = self.config.num_points, self.augment
        if aug.voxel[1] > 0:
            members = self._thin(members, rng.uniform(*aug.voxel), rng)
        if len(members) >= n_pts:
            rows = rng.choice(len(members), n_pts, replace=False)
            num_valid = n_pts
        else:
            rows = np.r_[rng.permutation(len(members)), rng.integers(0, len(members), n_pts - len(members))]
            num_valid = len(members)
        idx = members[rows]
        if aug.dropout > 0:
            drop = rng.random(n_pts) < rng.uniform(0, aug.dropout)
            drop[0] = False
            keep = np.flatnonzero(~drop)
            idx[drop] = idx[keep[rng.integers(0, len(keep), int(drop.sum()))]]
        z = self.prep.xyz[members, 2]
        cz = (float(z.min()) + float(z.max())) / 2 if self.config.z_centre == "block" else 0.0
        centre = np.array([centre_xy[0], centre_xy[1], cz])
        local = self.prep.xyz[idx].astype(np.float64) - centre
        rotation = flip = None
        if aug.rotate_z:
            t = rng.uniform(0, 2 * np.pi)
            c, s = np.cos(t), np.sin(t)
            rotation = np.array([[c, s], [-s, c]])
            local[:, :2] = local[:, :2] @ rotation
        if aug.flip:
            flip = np.where(rng.random(2) < 0.5, -1.0, 1.0)
            local[:, :2] *= flip
        local *= rng.uniform(*aug.scale)
        rgb = None
        coloured = self.config.use_rgb and self.prep.rgb is not None
        if coloured and aug.colour_jitter > 0:
            rgb = np.clip(self.prep.rgb[idx] + rng.normal(0, aug.colour_jitter, (n_pts, 3)), 0, 1)
        if coloured and aug.recolours:
            gain = rng.uniform(*aug.brightness) * rng.uniform(1 - aug.white_balance, 1 + aug.white_balance, 3)
            rgb = np.clip((self.prep.rgb[idx] if rgb is None else rgb) * gain, 0, 1).astype(np.float32)
        if coloured and aug.shading > 0:
            gain = random_shading(self.prep.xyz[idx], aug.shading, rng)
            rgb = np.clip((self.prep.rgb[idx] if rgb is None else rgb) * gain, 0, 1).astype(np.float32)
        if coloured and aug.colour_field > 0 and rng.random() < aug.colour_field:
            rgb = random_colour_field(self.prep.xyz[idx], rng)
        normals = None
        if self.config.use_normals and (rotation is not None or flip is not None):
            normals = rotate_normals(self.prep.normals[idx], rotation, flip)
        features = block_features(self.prep, idx, local, centre + local, self.config, rgb, normals)
        pick = lambda a: None if a is None else a[idx]  # noqa: E731
        return Block(idx, local.astype(np.float32), features, centre, num_valid, pick(self.prep.semantic), pick(self.prep.instance))
