"""A plain, slow reference of block merging: loops and dicts, the rules of the module docstring
of ``icm3d_cli.pipeline.merge`` written out one by one. Only for tests on small inputs."""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np

from icm3d_cli.pipeline.merge import BlockPrediction
from icm3d_cli.scan import InstanceInfo, Segmentation


def reference_merge(xyz: np.ndarray, blocks: list[BlockPrediction], num_classes: int,
                    voxel_size: float, overlap_threshold: float, min_points: int,
                    scan_min_points: int | None = None) -> Segmentation:
    n = len(xyz)
    scan_min = min_points if scan_min_points is None else scan_min_points
    # rule 1: voxels as tuples of floor((p - finite_min) / size)
    finite = [all(math.isfinite(float(c)) for c in p) for p in xyz]
    fin_pts = [tuple(float(c) for c in xyz[i]) for i in range(n) if finite[i]]
    lo = [min(p[a] for p in fin_pts) for a in range(3)] if fin_pts else [0.0] * 3
    voxel = {i: tuple(math.floor((float(xyz[i][a]) - lo[a]) / voxel_size) for a in range(3))
             for i in range(n) if finite[i]}

    grid: dict[tuple, int] = {}  # (voxel, class) -> raw id
    id_class: dict[int, int] = {}
    next_id = 1
    sem_sum: dict[int, np.ndarray] = {}
    votes: list[tuple[int, int, int]] = []  # (point, raw id, weight)
    contrib: list[tuple[int, float, int]] = []  # (raw id, score, points)

    for block in blocks:
        # rule 2: first row of every finite point
        first_row: dict[int, int] = {}
        for r, p in enumerate(block.point_index.tolist()):
            if finite[p] and p not in first_row:
                first_row[p] = r
        # rule 3: semantics
        for p, r in first_row.items():
            if p not in sem_sum:
                sem_sum[p] = np.zeros(num_classes, np.float32)
            if block.semantic.ndim == 2:
                sem_sum[p] = sem_sum[p] + block.semantic[r].astype(np.float32)
            elif block.semantic[r] >= 0:
                row = np.zeros(num_classes, np.float32)
                row[int(block.semantic[r])] = 1.0
                sem_sum[p] = sem_sum[p] + row
        # rule 4: block instances and their points
        members: dict[int, list[int]] = defaultdict(list)
        for p, r in first_row.items():
            j = int(block.instance[r])
            if j > 0:
                members[j].append(p)
        big = {j for j, pts in members.items() if len(pts) >= min_points}
        # rule 5: a voxel belongs to the local id (0 included) with most points in it, ties lower
        per_voxel: dict[tuple, Counter] = defaultdict(Counter)
        for p, r in first_row.items():
            per_voxel[voxel[p]][int(block.instance[r])] += 1
        owned: dict[int, set] = defaultdict(set)
        for v, c in per_voxel.items():
            top = max(c.values())
            owner = min(j for j, k in c.items() if k == top)
            if owner in big:
                owned[owner].add(v)
        kept = sorted(j for j in big if owned[j])
        # rule 6: decide against the grid as it was before the block
        decision: dict[int, int | None] = {}
        for j in kept:
            cls = int(block.instance_class[j - 1])
            overlap = Counter(grid[v, cls] for v in owned[j] if (v, cls) in grid)
            decision[j] = None
            if overlap:
                top = max(overlap.values())
                best = min(s for s, c in overlap.items() if c == top)
                if top / len(owned[j]) >= overlap_threshold:
                    decision[j] = best
        for j in kept:
            if decision[j] is None:
                decision[j] = next_id
                id_class[next_id] = int(block.instance_class[j - 1])
                next_id += 1
        for j in kept:
            cls = int(block.instance_class[j - 1])
            for v in owned[j]:
                if (v, cls) not in grid:
                    grid[v, cls] = decision[j]
        for j in kept:
            for p in members[j]:
                votes.append((p, decision[j], len(members[j])))
            contrib.append((decision[j], float(block.instance_score[j - 1]), len(members[j])))

    # rule 3: semantic class of each point
    semantic = np.full(n, -1, np.int32)
    for p, acc in sem_sum.items():
        if acc.max() > 0:
            semantic[p] = int(np.argmax(acc))

    # rules 6-7
    def resolve(vote_list: list[tuple[int, int, int]]) -> dict[int, int]:
        per_point: dict[int, Counter] = defaultdict(Counter)
        for p, s, w in vote_list:
            per_point[p][s] += w
        out = {}
        for p, c in per_point.items():
            top = max(c.values())
            tied = [s for s, k in c.items() if k == top]
            fb = grid.get((voxel[p], int(semantic[p])), 0)
            out[p] = fb if fb in tied else min(tied)
        return out

    winner = resolve(votes)
    size = Counter(winner.values())
    small = {s for s in range(1, next_id) if size.get(s, 0) < scan_min}
    if any(s in small for _, s, _ in votes):
        winner = resolve([v for v in votes if v[1] not in small])

    # rule 8
    first_point: dict[int, int] = {}
    for p in range(n):
        s = winner.get(p, 0)
        if s and s not in first_point:
            first_point[s] = p
    order = sorted(first_point, key=first_point.get)
    new_id = {s: i for i, s in enumerate(order, start=1)}
    num: dict[int, float] = defaultdict(float)
    den: dict[int, float] = defaultdict(float)
    for s, sc, cnt in contrib:
        num[s] += sc * cnt
        den[s] += cnt
    instance = np.zeros(n, np.int32)
    score = np.zeros(n, np.float32)
    for p in range(n):
        s = winner.get(p, 0)
        if s:
            instance[p] = new_id[s]
            score[p] = np.float32(num[s] / den[s])
    table = [InstanceInfo(new_id[s], id_class[s], float(np.float32(num[s] / den[s])),
                          int((instance == new_id[s]).sum())) for s in order]
    return Segmentation(instance, semantic, score, table)
