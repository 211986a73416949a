"""Sensor simulation: ray-cast meshes from scanner or camera poses with Open3D's RaycastingScene.

Only the first surface along each ray is returned, so occluded surfaces are missing exactly as in
a real scan. Density falls with distance because rays are spread over angles (a surface at range
r gets ~1/r^2 of them). Range noise is Gaussian along the ray with a range-dependent sigma.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from icm3d_cli.data.meshes import Mesh

NoiseModel = Callable[[np.ndarray], np.ndarray]  # range (m) -> sigma (m)


@dataclass
class Hits:
    """First-surface hits of a batch of rays: points, which mesh, surface normal, ray direction."""

    xyz: np.ndarray  # (M, 3) float64
    mesh_index: np.ndarray  # (M,) int64
    normal: np.ndarray  # (M, 3) float32
    direction: np.ndarray  # (M, 3) float32
    distance: np.ndarray  # (M,) float32, noise-free range


def laser_noise(base: float = 0.002, per_metre: float = 0.001) -> NoiseModel:
    """Terrestrial laser scanner: sigma grows linearly with range."""
    return lambda r: base + per_metre * r


def depth_camera_noise(base: float = 0.0012, quadratic: float = 0.0019) -> NoiseModel:
    """Structured-light / stereo depth camera: sigma grows with the square of range."""
    return lambda r: base + quadratic * np.square(np.maximum(r - 0.4, 0.0))


class RayCaster:
    """The meshes of one scene in an Embree BVH; geometry id ``i`` is ``meshes[i]``."""

    def __init__(self, meshes: Sequence[Mesh]) -> None:
        from icm3d_cli.open3d_import import import_open3d

        o3d = import_open3d()  # heavy: imported only where rays are cast

        self._scene = o3d.t.geometry.RaycastingScene()
        for i, mesh in enumerate(meshes):
            gid = self._scene.add_triangles(
                mesh.vertices.astype(np.float32), mesh.triangles.astype(np.uint32)
            )
            if gid != i:  # ids are assigned in order; the mapping below relies on it
                raise RuntimeError(f"unexpected geometry id {gid} for mesh {i}")

    def cast(self, rays: np.ndarray, min_range: float = 0.0, max_range: float = np.inf) -> Hits:
        """Cast ``rays (R, 6)`` (origin, unit direction); keep hits in ``[min_range, max_range]``."""
        out = self._scene.cast_rays(rays.astype(np.float32))
        t = out["t_hit"].numpy()
        keep = np.isfinite(t) & (t >= min_range) & (t <= max_range)
        t = t[keep]
        origin, direction = rays[keep, :3].astype(np.float64), rays[keep, 3:].astype(np.float32)
        return Hits(
            xyz=origin + direction.astype(np.float64) * t[:, None],
            mesh_index=out["geometry_ids"].numpy()[keep].astype(np.int64),
            normal=out["primitive_normals"].numpy()[keep],
            direction=direction,
            distance=t,
        )


def spherical_rays(origin: Sequence[float], count: int, rng: np.random.Generator, z_range: tuple[float, float] = (-0.97, 0.95)) -> np.ndarray:
    """``count`` rays from ``origin`` in uniformly random directions whose z component lies in
    ``z_range`` (a scanner on a tripod sees neither straight down nor straight up)."""
    z = rng.uniform(z_range[0], z_range[1], count)
    phi = rng.uniform(0.0, 2 * np.pi, count)
    rho = np.sqrt(1.0 - z * z)
    dirs = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
    return np.concatenate([np.broadcast_to(np.asarray(origin, dtype=np.float64), dirs.shape), dirs], axis=1)


def camera_rays(
    eye: Sequence[float], target: Sequence[float], count: int, rng: np.random.Generator,
    hfov_deg: float = 60.0, aspect: float = 4 / 3,
) -> np.ndarray:
    """``count`` rays through uniformly random image-plane positions of a pinhole camera at ``eye``
    looking at ``target`` (z up). Random rather than per-pixel, so repeated batches never repeat rays."""
    eye_a = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye_a
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    tx = np.tan(np.radians(hfov_deg) / 2)
    u = rng.uniform(-tx, tx, count)
    v = rng.uniform(-tx / aspect, tx / aspect, count)
    dirs = forward + u[:, None] * right + v[:, None] * down
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return np.concatenate([np.broadcast_to(eye_a, dirs.shape), dirs], axis=1)


def add_range_noise(hits: Hits, noise: NoiseModel, rng: np.random.Generator) -> np.ndarray:
    """Hit points moved along their rays by Gaussian range noise."""
    sigma = noise(hits.distance.astype(np.float64))
    dt = rng.normal(0.0, 1.0, len(hits.distance)) * sigma
    return hits.xyz + hits.direction.astype(np.float64) * dt[:, None]


def shade(base: np.ndarray, hits: Hits, rng: np.random.Generator, noise: float = 0.04) -> np.ndarray:
    """uint8 colours: per-hit base colour ``(M, 3)`` lit by a headlight (``|n . d|``), with
    multiplicative and additive noise like a camera's."""
    lambert = np.abs(np.einsum("ij,ij->i", hits.normal, hits.direction))
    light = 0.55 + 0.45 * lambert
    gain = 1.0 + rng.normal(0.0, noise, (len(base), 1))
    rgb = base * (light[:, None] * gain) + rng.normal(0.0, 3.0, base.shape)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def collect(
    caster: RayCaster,
    make_rays: Callable[[int], np.ndarray],
    num_points: int,
    rng: np.random.Generator,
    min_range: float = 0.0,
    max_range: float = np.inf,
    max_rounds: int = 4,
) -> Hits:
    """Cast batches from ``make_rays(count)`` until ``num_points`` hits are gathered (or
    ``max_rounds`` batches were cast), then keep a random ``num_points`` of them."""
    batches: list[Hits] = []
    have, rays = 0, int(num_points * 1.15) + 64
    for _ in range(max_rounds):
        hits = caster.cast(make_rays(rays), min_range, max_range)
        batches.append(hits)
        have += len(hits.distance)
        if have >= num_points:
            break
        rate = max(have / max(rays, 1), 0.05)
        rays = int((num_points - have) / rate * 1.2) + 64
    merged = Hits(*(np.concatenate([getattr(b, f) for b in batches]) for f in Hits.__dataclass_fields__))
    if have > num_points:
        pick = np.sort(rng.choice(have, num_points, replace=False))
        merged = Hits(*(getattr(merged, f)[pick] for f in Hits.__dataclass_fields__))
    return merged
