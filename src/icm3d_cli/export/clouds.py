"""Labelled clouds (what ``segment`` writes, or any file with instance/semantic labels) to the
formats other tools read.

Formats (output names for an input ``X.icm3d.ply`` or ``X.<ext>``, under the output folder):

- ``instances``: ``X.instances/<k>.ply`` (each instance's points, every field kept) and
  ``X.instances/index.json`` (id, file, class, score, point count per instance).
- ``scannet``: the ScanNet benchmark submission layout, ``S.txt`` with one line
  ``pred_mask/S_<id>.txt <label-id> <score>`` per instance (``<id>`` its instance id) and
  ``pred_mask/S_<id>.txt`` with one ``0``/``1`` line per point. ``S`` is the scene id where ``X``
  is a ScanNet scan's name (``scene0011_00_vh_clean_2`` -> ``scene0011_00``: the benchmark script
  pairs each file with the ground truth of that name), else ``X`` with whitespace as ``_`` (the
  script splits lines on it). Label ids are NYU40 ids of ScanNet's 18 benchmark classes: by
  class name (and the synthetic indoor classes through their ScanNet-20 mapping), or
  ``--label-map``'s for the classes it names; instances of other classes (ceiling, and wall and floor, which the benchmark
  does not score) are left out, and label-map ids the benchmark does not score are warned of.
  The confidence is the summary's instance score, else the mean of its points' scores, else 1
  (labels without scores, such as ground truth).
- ``s3dis``: ``X/X.txt`` (every point: ``x y z r g b``) and ``X/Annotations/<class>_<k>.txt``
  per instance (S3DIS names: the class name, or its S3DIS mapping for the synthetic classes, or
  ``--label-map``); as in S3DIS, where loaders rebuild a room from its annotations, every point
  lies in one: the points of no instance in one file per predicted class after the instances
  (all unassigned wall points in one ``wall_<k>.txt``), those of no class too as ``clutter``;
  no file holds a single point (:func:`without_single_points`); ``<class>`` has no ``_`` (the
  loaders split on it: :func:`s3dis_names`).
- ``las``: ``X.las``, LAS 1.4 point format 7 (rgb; 6 for a cloud without colours, 8 with
  ``nir``); ``laz``: the same as ``X.laz``, compressed. A labelled LAS/LAZ file, or a scan
  segmented from a LAS/LAZ file that is still there, keeps that file's scales, offsets and coordinate system records (WKT or GeoTIFF
  keys), and its 16-bit colours where the labelled cloud's 8-bit ones came from them (a
  labelled cloud that holds 16-bit colours itself gives those); otherwise coordinates are stored at 0.1 mm, or as fine as 32-bit integers allow over
  the cloud's extent. Classification from
  the semantic class: ``--label-map`` (name or index -> code), else the documented default
  64 + class index (the user-definable range), 1 (unclassified) for -1. Extra-bytes dimensions
  ``instance`` (int32), ``semantic`` (int32) and ``score`` (float32) hold the labels. The
  input's other numeric fields are kept: in the standard dimension of their name where they
  fit it (intensity, gps_time, return_number, ...), else as extra bytes of their own type (the
  input's classification as ``input_classification``).

No export replaces the file it reads, nor the scan that file was segmented from (the summary's
``input_path`` and ``input``), not even with ``--overwrite``, wherever the export runs from: a
cloud export named like either is named ``X.icm3d.<ext>`` instead (``X.las`` segmented beside
itself exports to ``X.icm3d.las``; :meth:`Labelled.target`).
- ``pcd``, ``npz``: every field, as ``icm3d convert`` writes them. The PCD is made for PCL
  (:func:`pcl_ready`): ``label`` (uint32, ``U 4``: the instance id, 0 for none) is the field
  PCL's ``PointXYZL`` and ``PointXYZRGBL`` read (PCL matches a field by name and type, so the
  int32 ``instance`` alone reaches it as nothing; a ``label`` of the cloud's own is kept as
  ``input_label``), and coordinates are float32 unless that would move a point by more than
  0.1 mm (PCL and Open3D's legacy reader read double coordinates as zeros; warned).
- ``csv``: a header line and one comma-separated row per point, every field (text and names
  quoted where RFC 4180 wants it).

An export rerun with ``--overwrite`` removes the files of the earlier one in its folders that it
does not write again (:func:`remove_stale`).
- ``colored-ply``: a PLY whose colours show the instances (``--color-by semantic`` for classes),
  the input colours kept as ``input_red/green/blue``.

Class names come from ``--classes`` (one per line), else the ``X.icm3d.json`` summary beside the
input, else the file itself (NPZ), else ``class_<k>``.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.io.atomic import atomic_path, check_writable, write_bytes_atomic
from icm3d_cli.io.class_list import read_class_list
from icm3d_cli.scan import Scan, Segmentation

log = logging.getLogger("icm3d")

FORMATS = ("instances", "scannet", "s3dis", "las", "laz", "pcd", "npz", "csv", "colored-ply")
LAS_UNCLASSIFIED = 1
LAS_USER_BASE = 64


@dataclass(frozen=True)
class Exported:
    """What exporting one cloud wrote: its main output file, and how many instances it holds."""

    path: Path
    instances: int


@dataclass
class Labelled:
    """A labelled cloud ready to export: the scan (labels as ``scan.instance``/``semantic``),
    per-point ``score`` (zeros when the file has none), class names, and the base name ``X``."""

    scan: Scan
    instance: np.ndarray
    semantic: np.ndarray
    score: np.ndarray
    class_names: list[str]
    name: str
    # files an export must never replace: the labelled file and the scan segment read
    protected: tuple[Path, ...] = ()
    # False when no class list was found and the names are placeholders (class_0, class_1, ...)
    names_known: bool = True
    # False when the file has no per-point score (ground truth, another tool's labels)
    scored: bool = True
    # the summary's score of each instance, by id, with its point count: the figures segment printed
    summary_scores: Mapping[int, tuple[float, int]] = field(default_factory=dict)

    def target(self, out: Path, suffix: str) -> Path:
        """``out/X.<suffix>``, or ``out/X.icm3d.<suffix>`` where that name is taken by the file
        this cloud was read or segmented from (``site.las`` segmented beside itself exports to
        ``site.icm3d.las``; the ``.icm3d.`` marks it as predictions wherever icm3d meets it)."""
        path = out / f"{self.name}.{suffix}"
        if path.resolve() in self.protected:
            log.info("%s is the scan %s came from: writing %s.icm3d.%s", path.name, self.name, self.name, suffix)
            return out / f"{self.name}.icm3d.{suffix}"
        return path

    def check_target(self, path: Path, overwrite: bool) -> None:
        """Refuse ``path`` if it is one of :attr:`protected` (whatever ``overwrite``), else if it
        exists without ``overwrite``."""
        target = path.resolve()
        for k, source in enumerate(self.protected):
            if target == source:
                what = "its input" if k == 0 else "the scan it was segmented from"
                raise UsageError(f"the output {path} would replace {what}; choose another -o folder")
        check_writable(path, overwrite)

    def instance_ids(self) -> np.ndarray:
        return np.unique(self.instance[self.instance > 0])

    def class_name(self, k: int) -> str:
        return self.class_names[k] if 0 <= k < len(self.class_names) else f"class_{k}"

    def instance_score(self, k: int, mask: np.ndarray) -> float | None:
        """Instance ``k``'s score: the summary's where it lists ``k`` with as many points (the same
        rounding as there), else the mean of its points' scores; None if the file has none."""
        found = self.summary_scores.get(k)
        if found is not None and found[1] == int(np.count_nonzero(mask)):
            return found[0]
        return float(self.score[mask].astype(np.float64).mean()) if self.scored else None

    def instance_class(self, mask: np.ndarray) -> int:
        """The most frequent class >= 0 of the points in ``mask`` (ties: the lower), -1 if none."""
        values = self.semantic[mask]
        values = values[values >= 0]
        return int(np.bincount(values).argmax()) if len(values) else -1


def base_name(path: Path) -> str:
    name = path.name
    return name.split(".icm3d.")[0] if ".icm3d." in name else path.stem


def load_labelled(path: Path, classes: list[str] | None = None, fields: str | None = None) -> Labelled:
    """Read a labelled cloud; a file without instance labels is an input error."""
    from icm3d_cli.io import read_scan

    scan = read_scan(path, fields=fields)
    if scan.instance is None:
        raise InputError("has no instance labels (an 'instance' field; name another with --fields instance=NAME)", path)
    semantic = scan.semantic if scan.semantic is not None else np.full(scan.num_points, -1, np.int32)
    # a file's score belongs to the instance field read by default: labels named with --fields
    # (instance=gt_instance: the ground truth beside segment's predictions) are unscored
    from icm3d_cli.io.fields import FieldMap

    named = FieldMap.parse(fields).instance
    predicted = named is None or named.lower() == "instance"
    score = scan.extra.get("score")
    scored = predicted and score is not None and score.ndim == 1
    score = score.astype(np.float32) if scored else np.zeros(scan.num_points, np.float32)
    names = classes
    doc: dict = {}
    summary = path.with_name(base_name(path) + ".icm3d.json")
    if summary.is_file():
        try:
            doc = json.loads(summary.read_text(encoding="utf-8"))
            if not isinstance(doc, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as e:  # as evaluate does: its class names would be lost unseen
            if classes is None:
                raise InputError(f"cannot read the summary beside it, {summary.name} ({e}); its class names come "
                                 "from there: fix or remove it, or give --classes", path) from None
            log.warning("%s: cannot read the summary beside it, %s (%s); the class names come from --classes",
                        path, summary.name, e)
            doc = {}
    if names is None:
        found = doc.get("classes")
        names = [str(n) for n in found] if isinstance(found, list) and found else None
    if names is None and scan.class_names:
        names = list(scan.class_names)
    known = names is not None
    if names is None:
        top = int(semantic.max(initial=-1))
        names = [f"class_{k}" for k in range(top + 1)]
    protected = source_files(path, doc.get("input"), doc.get("input_path"))
    return Labelled(scan, scan.instance, semantic, score, names, base_name(path), protected, names_known=known,
                    scored=scored, summary_scores=summary_scores(doc) if predicted else {})


def summary_scores(doc: Mapping) -> dict[int, tuple[float, int]]:
    """``{id: (score, num_points)}`` of a segment summary's instances (entries that lack them skipped)."""
    out: dict[int, tuple[float, int]] = {}
    rows = doc.get("instances")
    for row in rows if isinstance(rows, list) else []:
        try:
            out[int(row["id"])] = (float(row["score"]), int(row["num_points"]))
        except (KeyError, TypeError, ValueError):
            continue
    return out


def source_files(labelled: Path, recorded: object, recorded_path: object = None) -> tuple[Path, ...]:
    """The labelled file, then where the scan it was segmented from may lie: the summary's
    ``input_path`` (absolute, as segment resolved it), its ``input`` (as segment was given it:
    relative to the working directory segment ran in, which summaries before ``input_path``
    leave unknown, so tried from here) and that name beside the labelled file."""
    out = [labelled.resolve()]
    if isinstance(recorded_path, str) and recorded_path:
        out.append(Path(recorded_path).resolve())
    if isinstance(recorded, str) and recorded:
        given = Path(recorded)
        out += [given.resolve(), (labelled.parent / given.name).resolve()]
    return tuple(dict.fromkeys(out))


# --- label maps ------------------------------------------------------------------------------


def parse_label_map(path: Path) -> dict[str, str]:
    """``--label-map FILE``: a JSON object, or lines ``NAME ID`` / ``NAME=ID`` (``#`` comments);
    keys are class names or class indices."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise InputError(f"cannot read the label map ({e.strerror or e})", path) from None
    if text.lstrip().startswith("{"):
        try:
            doc = json.loads(text)
        except ValueError as e:
            raise InputError(f"label map is not valid JSON ({e})", path) from None
        return {str(k): str(v) for k, v in doc.items()}
    out: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        key, sep, value = line.partition("=") if "=" in line else line.rpartition(" ")
        if not sep or not key.strip() or not value.strip():
            raise InputError(f"label map line {number}: expected 'NAME ID' or 'NAME=ID', got {line!r}", path)
        out[key.strip()] = value.strip()
    return out


def warn_unknown_label_map_keys(label_map: Mapping[str, str] | None, class_names: Sequence[str],
                                 warned: set[tuple[str, ...]]) -> None:
    """Name the --label-map entries that match no class name or index (a typo would otherwise
    leave that class at its default code silently), once per set of them in ``warned`` (one run)."""
    if not label_map:
        return
    known = {n for n in class_names} | {n.lower() for n in class_names} | {str(k) for k in range(len(class_names))}
    unknown = tuple(sorted(k for k in label_map if k not in known))
    if unknown and unknown not in warned:
        warned.add(unknown)
        log.warning("--label-map names %s, which %s none of the classes (%s)", ", ".join(map(repr, unknown)),
                    "is" if len(unknown) == 1 else "are", ", ".join(class_names))


def _lookup(label_map: Mapping[str, str], k: int, name: str) -> str | None:
    for key in (name, name.lower(), str(k)):
        if key in label_map:
            return label_map[key]
    return None


SCANNET_SCENE = re.compile(r"(scene\d{4}_\d{2})(?:_vh_clean(?:_2)?)?")


def scannet_name(name: str) -> str:
    """The base name of a scan's ScanNet submission files: a ScanNet scan's scene id (the name of
    its ground-truth file, which the benchmark script pairs predictions with), else the name with
    whitespace as ``_`` (the script splits each line on whitespace)."""
    scene = SCANNET_SCENE.fullmatch(name)
    return scene.group(1) if scene else re.sub(r"\s+", "_", name)


def scannet_benchmark_ids() -> frozenset[int]:
    """The NYU40 ids ScanNet's instance benchmark scores (its VALID_CLASS_IDS: 18 classes)."""
    from icm3d_cli.data.classes import SCANNET20_CLASSES, SCANNET20_NYU40_IDS, SCANNET_INSTANCE_CLASSES

    nyu = dict(zip(SCANNET20_CLASSES, SCANNET20_NYU40_IDS))
    return frozenset(nyu[name] for name in SCANNET_INSTANCE_CLASSES)


def scannet_ids(class_names: Sequence[str], label_map: Mapping[str, str] | None, names_known: bool = True) -> dict[int, int]:
    """Class index -> ScanNet (NYU40) label id: ``label_map``'s id for the classes it names, else
    the class's own among ScanNet's 18 benchmark classes (as S3DIS names and LAS codes do)."""
    from icm3d_cli.data.classes import INDOOR_TO_SCANNET20, SCANNET20_CLASSES, SCANNET20_NYU40_IDS

    scored = scannet_benchmark_ids()
    nyu = {name: i for name, i in zip(SCANNET20_CLASSES, SCANNET20_NYU40_IDS) if i in scored}
    out: dict[int, int] = {}
    for k, name in enumerate(class_names):
        if label_map is not None:
            value = _lookup(label_map, k, name)
            if value is not None:
                out[k] = _int(value, f"label map value for {name!r}")
                continue
        target = INDOOR_TO_SCANNET20.get(name, name) if name not in nyu else name
        if target in nyu:
            out[k] = nyu[target]
    unscored = sorted({i for i in out.values() if i not in scored})
    if unscored:
        log.warning("--label-map gives ids that ScanNet's instance benchmark does not score: %s (it scores %s "
                    "and skips the rest)", ", ".join(map(str, unscored)), " ".join(map(str, sorted(scored))))
    if not out:
        if not names_known and label_map is None:
            raise UsageError("the class names are unknown (no X.icm3d.json beside the input, none in the file); "
                             "pass --classes FILE, or --label-map FILE (class index -> NYU40 id)")
        raise UsageError("no class has a ScanNet label id; pass --label-map FILE (class name -> NYU40 id)")
    return out


def s3dis_names(class_names: Sequence[str], label_map: Mapping[str, str] | None) -> dict[int, str]:
    """Class index -> the class part of its annotation files' names: ``label_map``'s, else the
    class's own S3DIS name (or the synthetic classes' S3DIS mapping), else its own name. S3DIS
    loaders read a file's class up to the first ``_`` of its name, so runs of anything but
    letters, digits and ``-`` become one ``-`` (``shower curtain`` -> ``shower-curtain``)."""
    from icm3d_cli.data.classes import INDOOR_TO_S3DIS, S3DIS_CLASSES

    out: dict[int, str] = {}
    for k, name in enumerate(class_names):
        value = _lookup(label_map, k, name) if label_map is not None else None
        if value is None:
            value = name if name in S3DIS_CLASSES else (INDOOR_TO_S3DIS.get(name) or name)
        out[k] = re.sub(r"[^\w-]+|_+", "-", value).strip("-") or f"class{k}"
    return out


def las_codes(class_names: Sequence[str], label_map: Mapping[str, str] | None) -> np.ndarray:
    """``(C + 1,)`` uint8 classification codes; the last entry is for semantic -1."""
    codes = np.full(len(class_names) + 1, LAS_UNCLASSIFIED, np.int64)
    for k, name in enumerate(class_names):
        value = _lookup(label_map, k, name) if label_map is not None else None
        codes[k] = _int(value, f"label map value for {name!r}") if value is not None else LAS_USER_BASE + k
    mapped = {k for k, n in enumerate(class_names) if label_map is not None and _lookup(label_map, k, n) is not None}
    bad = sorted({int(c) for c in codes if not 0 <= c <= 255})
    if any(not 0 <= codes[k] <= 255 for k in mapped):
        raise UsageError(f"--label-map gives LAS classification codes outside 0..255: {', '.join(map(str, bad))}")
    if bad:
        raise UsageError(f"LAS classification codes must lie in 0..255, and the {len(class_names)} classes' default "
                         f"codes (64 + class index) reach {max(bad)}: give them codes with --label-map")
    return codes.astype(np.uint8)


def _int(value: str, what: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise UsageError(f"{what} must be an integer, got {value!r}") from None


# --- writers ---------------------------------------------------------------------------------


def _segmentation(cloud: Labelled) -> Segmentation:
    return Segmentation(cloud.instance.astype(np.int32), cloud.semantic.astype(np.int32), cloud.score)


def _plain(cloud: Labelled) -> Scan:
    """The scan without its labels and score (the writers add them back from the segmentation,
    under the names instance/semantic/score)."""
    from dataclasses import replace

    sources = {k: v for k, v in cloud.scan.field_sources.items() if k == "rgb"}
    return replace(cloud.scan, instance=None, semantic=None, field_sources=sources,
                   extra={k: v for k, v in cloud.scan.extra.items() if k != "score"})


def write_instances(cloud: Labelled, out: Path, overwrite: bool) -> Path:
    from icm3d_cli.io import write_scan

    folder = out / f"{cloud.name}.instances"
    index_path = folder / "index.json"
    cloud.check_target(index_path, overwrite)
    rows = []
    scan = _plain(cloud)
    seg = _segmentation(cloud)
    for k in cloud.instance_ids().tolist():
        mask = cloud.instance == k
        part = scan.subset(mask)
        part_seg = Segmentation(seg.instance[mask], seg.semantic[mask], seg.score[mask])
        file = folder / f"{k}.ply"
        write_scan(file, part, part_seg, overwrite=True)
        cls = cloud.instance_class(mask)
        rows.append({"id": k, "file": file.name, "class_id": cls, "class_name": cloud.class_name(cls) if cls >= 0 else None,
                     "score": _rounded(cloud.instance_score(k, mask)), "num_points": int(mask.sum())})
    doc = {"input": str(cloud.scan.source), "num_points": cloud.scan.num_points, "classes": cloud.class_names, "instances": rows}
    write_bytes_atomic(index_path, (json.dumps(doc, indent=2) + "\n").encode(), overwrite=True)
    remove_stale(folder, re.compile(r"\d+\.ply"), {row["file"] for row in rows})
    return index_path


def remove_stale(folder: Path, names: re.Pattern, written: set[str]) -> None:
    """Delete the files of ``folder`` whose names ``names`` matches and that this export did not
    write: an earlier export's (an ``--overwrite`` of a cloud with fewer instances), which a
    reader of the folder would take for part of this one (S3DIS loaders rebuild a room from every
    file in its Annotations)."""
    if not folder.is_dir():
        return
    for path in folder.iterdir():
        if path.name not in written and names.fullmatch(path.name) and path.is_file():
            path.unlink()


def _rounded(score: float | None) -> float | None:
    return None if score is None else round(score, 6)


def write_scannet(cloud: Labelled, out: Path, overwrite: bool, label_map: Mapping[str, str] | None) -> Exported:
    """ScanNet's submission layout; instances whose class has no ScanNet id are left out (with a
    warning naming those classes: the benchmark scores only its own classes)."""
    ids = scannet_ids(cloud.class_names, label_map, cloud.names_known)
    name = scannet_name(cloud.name)
    main = out / f"{name}.txt"
    cloud.check_target(main, overwrite)
    lines = []
    left_out: dict[str, int] = {}
    for inst in cloud.instance_ids().tolist():
        mask = cloud.instance == inst
        cls = cloud.instance_class(mask)
        if cls not in ids:
            what = cloud.class_name(cls) if cls >= 0 else "no class"
            left_out[what] = left_out.get(what, 0) + 1
            continue
        mask_name = f"pred_mask/{name}_{inst}.txt"
        write_bytes_atomic(out / mask_name, ("\n".join(mask.astype(np.uint8).astype(str).tolist()) + "\n").encode(), overwrite=True)
        score = cloud.instance_score(inst, mask)  # unscored labels (ground truth): all equally sure
        lines.append(f"{mask_name} {ids[cls]} {1.0 if score is None else score:.6f}")
    write_bytes_atomic(main, ("\n".join(lines) + "\n" if lines else "").encode(), overwrite=True)
    if overwrite:  # an earlier export's masks of instances no longer there
        remove_stale(out / "pred_mask", re.compile(re.escape(name) + r"_\d+\.txt"),
                     {line.split()[0].removeprefix("pred_mask/") for line in lines})
    if left_out:
        detail = ", ".join(f"{what} {n}" for what, n in sorted(left_out.items(), key=lambda item: (-item[1], item[0])))
        log.warning("%s: %d of %d instances left out, their class is none of ScanNet's 18 benchmark classes (%s); "
                    "give them ids with --label-map", cloud.scan.source or cloud.name, sum(left_out.values()),
                    len(lines) + sum(left_out.values()), detail)
    return Exported(main, len(lines))


def _xyz_rgb_text(scan: Scan, mask: np.ndarray) -> bytes:
    xyz = scan.xyz[mask].astype(np.float64)
    rgb = scan.rgb[mask] if scan.rgb is not None else np.zeros((len(xyz), 3), np.uint8)
    lines = [f"{x:.6f} {y:.6f} {z:.6f} {r} {g} {b}" for (x, y, z), (r, g, b) in zip(xyz.tolist(), rgb.tolist())]
    return ("\n".join(lines) + "\n").encode() if lines else b""


def write_s3dis(cloud: Labelled, out: Path, overwrite: bool, label_map: Mapping[str, str] | None) -> Path:
    from icm3d_cli.data.classes import S3DIS_CLASSES

    names = s3dis_names(cloud.class_names, label_map)
    room = out / cloud.name
    main = room / f"{cloud.name}.txt"
    cloud.check_target(main, overwrite)
    annotations = room / "Annotations"
    listed = re.compile(r"[^.].*\.txt")  # the files S3DIS loaders read there: every *.txt
    if not overwrite and annotations.is_dir() and any(listed.fullmatch(p.name) for p in annotations.iterdir()):
        raise UsageError(f"{annotations} holds annotations already (use --overwrite to replace them)")
    counter: dict[str, int] = {}
    written: set[str] = set()
    foreign: set[str] = set()
    finite = cloud.scan.finite_mask()
    if not finite.all():
        log.warning("%s: the S3DIS export leaves out the %d points with non-finite coordinates",
                    cloud.scan.source, int(np.count_nonzero(~finite)))
    parts = [(cloud.instance_class(mask), mask) for mask in
             ((cloud.instance == inst) & finite for inst in cloud.instance_ids().tolist())]
    rest = (cloud.instance <= 0) & finite  # in S3DIS every point lies in an annotation: these by class
    parts += [(int(cls), rest & (cloud.semantic == cls)) for cls in np.unique(cloud.semantic[rest])]
    for cls, mask in without_single_points(parts):
        name = names.get(cls, "clutter") if cls >= 0 else "clutter"
        if name not in S3DIS_CLASSES:
            foreign.add(name)
        counter[name] = counter.get(name, 0) + 1
        written.add(f"{name}_{counter[name]}.txt")
        write_bytes_atomic(annotations / f"{name}_{counter[name]}.txt", _xyz_rgb_text(cloud.scan, mask), overwrite=True)
    write_bytes_atomic(main, _xyz_rgb_text(cloud.scan, finite), overwrite=True)
    remove_stale(annotations, listed, written)
    if foreign:
        log.warning("%s: annotations of %s, which %s none of S3DIS's 13 classes: S3DIS loaders read such files as "
                    "clutter or refuse them (map them with --label-map)", cloud.scan.source or cloud.name,
                    ", ".join(sorted(foreign)), "is" if len(foreign) == 1 else "are")
    return main


def without_single_points(parts: list[tuple[int, np.ndarray]]) -> list[tuple[int, np.ndarray]]:
    """S3DIS annotations ``(class, mask)`` with no file of one point: S3DIS loaders read each with
    ``np.loadtxt``, which gives a one-line file as a 1-D row, and the usual collect script then
    fails. Parts without points are left out (an instance whose points are all non-finite); the
    points of one-point parts join the clutter (class -1), or a clutter of their own when they are
    several; a single one left over joins the largest part."""
    parts = [(c, m) for c, m in parts if np.count_nonzero(m)]
    lone = [m for _, m in parts if np.count_nonzero(m) == 1]
    if not lone or len(parts) == 1:
        return parts
    kept = [(c, m) for c, m in parts if np.count_nonzero(m) != 1]
    points = np.logical_or.reduce(lone)
    clutter = next((j for j in reversed(range(len(kept))) if kept[j][0] < 0), None)  # the leftovers come last
    if clutter is None and len(lone) > 1:
        return kept + [(-1, points)]
    j = clutter if clutter is not None else max(range(len(kept)), key=lambda k: np.count_nonzero(kept[k][1]))
    kept[j] = (kept[j][0], kept[j][1] | points)
    return kept


def write_las(cloud: Labelled, out: Path, overwrite: bool, label_map: Mapping[str, str] | None,
              suffix: str = "las") -> Path:
    """``X.las``, or ``X.laz`` (``suffix="laz"``: the same points, compressed by lazrs)."""
    try:
        import laspy
    except ImportError:
        raise UsageError(f"{suffix.upper()} export needs laspy: install the extra with  pip install 'icm3d[las]'") from None
    if suffix == "laz" and not laspy.LazBackend.detect_available():
        raise UsageError("LAZ export needs a LAZ backend: install the extra with  pip install 'icm3d[las]' (lazrs)")
    path = cloud.target(out, suffix)
    cloud.check_target(path, overwrite)
    scan = cloud.scan
    finite = scan.finite_mask()
    if not finite.all():
        raise InputError(f"{int((~finite).sum())} points have non-finite coordinates, which LAS cannot store", scan.source)
    codes = las_codes(cloud.class_names, label_map)
    header = laspy.LasHeader(point_format=las_point_format(scan), version="1.4")
    header.generating_software = "icm3d"
    xyz = scan.xyz.astype(np.float64)
    source_path, source = source_las_header(cloud) or (None, None)
    if source is None and any(p.suffix.lower() in (".las", ".laz") for p in cloud.protected[1:]):
        log.warning("%s: the LAS/LAZ scan it was segmented from is not where its summary says (or holds other "
                    "points), so the export takes a grid of its own and carries no coordinate system", cloud.scan.source)
    if source is not None:  # the scan came from this LAS file: its grid, coordinate system, identity
        header.offsets, header.scales = np.asarray(source.offsets), np.asarray(source.scales)
        copy_las_identity(source, header)
        crs = [v for v in list(source.vlrs) + list(getattr(source, "evlrs", None) or []) if type(v).__name__ in LAS_CRS_RECORDS]
        header.vlrs.extend(crs)
        header.global_encoding.wkt = any(type(v).__name__ == "WktCoordinateSystemVlr" for v in crs)
        if crs and not header.global_encoding.wkt:
            log.warning("%s: its coordinate system is carried as the GeoTIFF keys of %s, but LAS 1.4 point format %d "
                        "(what the export writes) expects WKT: strict LAS 1.4 readers may ignore it", path.name,
                        source_path.name, header.point_format.id)
    else:
        header.offsets, header.scales = np.floor(xyz.min(axis=0)), las_scales(xyz)
    standard, extra = las_fields(cloud, header.point_format)
    header.add_extra_dims([laspy.ExtraBytesParams(name="instance", type=np.int32, description="icm3d instance id"),
                           laspy.ExtraBytesParams(name="semantic", type=np.int32, description="icm3d class index"),
                           laspy.ExtraBytesParams(name="score", type=np.float32, description="icm3d instance score")]
                          + [laspy.ExtraBytesParams(name=name, type=values.dtype) for name, values in extra.items()])
    las = laspy.LasData(header)
    try:
        las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    except OverflowError:
        raise InputError("its coordinates do not fit the LAS grid of its source scan "
                         f"(scales {list(header.scales)}, offsets {list(header.offsets)})", scan.source) from None
    for name, values in {**standard, **extra}.items():
        las[name] = values
    for name in ("return_number", "number_of_returns"):  # LAS numbers returns from 1: one return each
        if name not in standard:
            las[name] = np.ones(scan.num_points, np.uint8)
    if scan.rgb is not None:
        rgb16 = las_colours(scan.rgb_stored)  # the labelled file's own 16-bit colours
        if rgb16 is None and source_path is not None:
            rgb16 = source_las_colours(source_path, scan.rgb)
        if rgb16 is None:
            rgb16 = scan.rgb.astype(np.uint16) * 257
        las.red, las.green, las.blue = rgb16[:, 0], rgb16[:, 1], rgb16[:, 2]
    semantic = cloud.semantic.astype(np.int64)
    las.classification = codes[np.where((semantic >= 0) & (semantic < len(cloud.class_names)), semantic, len(cloud.class_names))]
    las.instance = cloud.instance.astype(np.int32)
    las.semantic = cloud.semantic.astype(np.int32)
    las.score = cloud.score.astype(np.float32)
    with atomic_path(path, overwrite) as tmp:
        las.write(str(tmp))
    return path


def las_point_format(scan: Scan) -> int:
    """The LAS 1.4 point format of the export: 7 with colours (8 when the scan also has ``nir``),
    6 without (format 7 would give every point a black colour)."""
    if scan.rgb is None:
        return 6
    return 8 if "nir" in scan.extra else 7


def copy_las_identity(source, header) -> None:
    """The source LAS header's identity on the export's: file source id, project GUID, system
    identifier and the GPS time type (the source's, standard GPS time or week seconds, as its
    gps_time values are); the export names icm3d as the generating software."""
    header.file_source_id = source.file_source_id
    header.uuid = source.uuid
    header.system_identifier = source.system_identifier
    header.global_encoding.gps_time_type = source.global_encoding.gps_time_type
    header.generating_software = "icm3d"


LAS_CRS_RECORDS = ("WktCoordinateSystemVlr", "GeoKeyDirectoryVlr", "GeoDoubleParamsVlr", "GeoAsciiParamsVlr")
LAS_FINEST_SCALE = 1e-4
LAS_SCAN_ANGLE_UNIT = 0.006  # degrees per step of scan_angle in point formats 6-10
LAS_INT_SPAN = 2**31 - 2


def las_scales(xyz: np.ndarray) -> np.ndarray:
    """Per-axis LAS scales: 0.1 mm, or the finest power of ten at which the axis's extent (from
    an offset at its floored minimum) fits LAS's 32-bit integers (a 300 m site in millimetres
    needs 1e-3)."""
    span = np.ceil(xyz.max(axis=0)) - np.floor(xyz.min(axis=0)) if len(xyz) else np.zeros(3)
    scales = np.full(3, LAS_FINEST_SCALE)
    for axis in range(3):
        while span[axis] / scales[axis] > LAS_INT_SPAN:
            scales[axis] *= 10.0
    return scales


def source_las_header(cloud: Labelled):
    """``(path, header)`` of the LAS/LAZ file ``cloud`` was read from (a labelled LAS: its
    ground truth, another tool's labels), or else segmented from (its summary's input), if that
    file is still there and holds as many points; else None."""
    import laspy

    for path in cloud.protected:
        if path.suffix.lower() not in (".las", ".laz") or not path.is_file():
            continue
        try:
            with laspy.open(str(path)) as reader:
                header = reader.header
        except Exception:  # noqa: BLE001 (laspy raises many types; an unreadable source is no source)
            continue
        if header.point_count == cloud.scan.num_points:
            return path, header
    return None


def las_colours(stored: np.ndarray | None) -> np.ndarray | None:
    """A cloud's stored colours (``Scan.rgb_stored``) as LAS's 16-bit ones, where they are
    integers of 16 bits (as LAS and a segment output of a LAS scan hold them); else None."""
    if stored is None or stored.dtype.kind not in "iu":
        return None
    if len(stored) and (stored.min() < 0 or stored.max() > 65535):
        return None
    return stored.astype(np.uint16)


def source_las_colours(path: Path, rgb: np.ndarray) -> np.ndarray | None:
    """The source LAS file's own 16-bit colours ``(N, 3)`` where they are the colours ``rgb`` was
    read from (the labelled cloud holds them as 8 bits), so an export keeps their precision; else
    None."""
    import laspy

    from icm3d_cli.io.fields import to_uint8_colours

    try:
        with laspy.open(str(path)) as reader:
            if not {"red", "green", "blue"} <= set(reader.header.point_format.dimension_names):
                return None
            if reader.header.point_count != len(rgb):
                return None
            rgb16 = np.empty(rgb.shape, np.uint16)
            start = 0
            for points in reader.chunk_iterator(1_000_000):  # not the whole file in memory at once
                stop = start + len(points)
                rgb16[start:stop] = np.stack([np.asarray(points[c]) for c in ("red", "green", "blue")], axis=1)
                start = stop
    except Exception:  # noqa: BLE001 (laspy raises many types; then the 8-bit colours it is)
        return None
    if start != len(rgb):
        return None
    # the 16-bit values reduce to the 8-bit ones as reading does (scaled down unless all fit 8 bits)
    return rgb16 if np.array_equal(to_uint8_colours(rgb16), rgb) else None


LAS_OWN = {"x", "y", "z", "red", "green", "blue", "instance", "semantic", "score"}
LAS_NAME_BYTES = 32


def las_fields(cloud: Labelled, point_format) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The input's other fields for a LAS file of ``point_format``: ``(standard, extra)``.
    A field named like a standard dimension (intensity, gps_time, return_number, ...) whose
    values fit it goes there; the others become extra-bytes dimensions of their own type
    (``classification`` as ``input_classification``: the standard one holds the classes). A
    legacy ``scan_angle_rank`` (whole degrees, LAS point formats 0-5) becomes format 6+'s
    ``scan_angle`` (steps of 0.006 degrees).
    Non-numeric fields are left out."""
    from icm3d_cli.io.fields import output_columns, scalar_columns

    standard: dict[str, np.ndarray] = {}
    extra: dict[str, np.ndarray] = {}
    names = set(point_format.dimension_names)
    for name, values in scalar_columns(output_columns(_plain(cloud), _segmentation(cloud))).items():
        if name in LAS_OWN or values.dtype.kind not in "biuf":
            continue
        values = values.astype(np.uint8) if values.dtype.kind == "b" else values
        if name == "scan_angle_rank" and "scan_angle" in names and "scan_angle" not in standard:
            angle = np.rint(values.astype(np.float64) / LAS_SCAN_ANGLE_UNIT)  # whole degrees -> 0.006 degree steps
            if len(angle) == 0 or np.abs(angle).max() <= np.iinfo(np.int16).max:
                standard["scan_angle"] = angle.astype(np.int16)
                continue
        if name in names and name != "classification":
            info = point_format.dimension_by_name(name)
            integral = values.dtype.kind in "iu" or bool(np.all(np.mod(values, 1) == 0))
            fits = info.kind.name == "FloatingPoint" or (
                integral and len(values) > 0 and info.min <= values.min() and values.max() <= info.max)
            if fits or len(values) == 0:
                standard[name] = values
                continue
        label = name if name not in names else f"input_{name}"
        label = label.encode("utf-8")[:LAS_NAME_BYTES].decode("utf-8", "ignore")
        while label in extra or label in names or label in LAS_OWN:
            label = "_" + label[:LAS_NAME_BYTES - 1]
        extra[label] = values.astype(values.dtype.newbyteorder("<"))
    return standard, extra


def write_csv(cloud: Labelled, out: Path, overwrite: bool) -> Path:
    from icm3d_cli.io.fields import output_columns, scalar_columns

    path = cloud.target(out, "csv")
    cloud.check_target(path, overwrite)
    columns = scalar_columns(output_columns(_plain(cloud), _segmentation(cloud)))
    formats = []
    table = np.empty((cloud.scan.num_points, len(columns)), dtype=object)
    for j, (name, values) in enumerate(columns.items()):
        kind = values.dtype.kind
        if kind in "US":  # text: quoted, as RFC 4180 has it
            values = np.array([csv_quoted(v.decode("utf-8", "replace") if kind == "S" else str(v)) for v in values.tolist()], object)
        elif kind not in "biuf":
            raise InputError(f"field {name!r} holds {values.dtype} values, which CSV cannot store", cloud.scan.source)
        formats.append("%s" if kind in "US" else "%d" if kind in "iub" else "%.17g" if values.dtype.itemsize > 4 else "%.9g")
        table[:, j] = values
    header = ",".join(csv_quoted(name) for name in columns)
    with atomic_path(path, overwrite) as tmp:
        np.savetxt(tmp, table, fmt=formats, delimiter=",", header=header, comments="", encoding="utf-8")
    return path


def csv_quoted(text: str) -> str:
    """A CSV cell: ``text`` as it is, or in double quotes (its own doubled) where it holds a
    comma, a quote, a line break or edge spaces (RFC 4180)."""
    if any(c in text for c in ',"\r\n') or text != text.strip():
        return '"' + text.replace('"', '""') + '"'
    return text


def write_copy(cloud: Labelled, out: Path, overwrite: bool, fmt: str, color_by: str = "instance") -> Path:
    """pcd, npz and colored-ply: the whole cloud through ``io.write_scan``."""
    from icm3d_cli.io import write_scan

    scan = _plain(cloud)
    if cloud.names_known:  # NPZ stores them (``class_names``), so the file evaluates on its own
        scan.class_names = list(cloud.class_names)
    seg = _segmentation(cloud)
    if fmt == "colored-ply":
        from icm3d_cli.pipeline.segment_batch import coloured_scan

        path = out / f"{cloud.name}.colored.ply"
        scan = coloured_scan(scan, seg, color_by)
    else:
        path = cloud.target(out, fmt)
    if fmt == "pcd":
        scan = pcl_ready(scan, seg)
    cloud.check_target(path, overwrite)
    return write_scan(path, scan, seg, overwrite=overwrite)


PCL_FLOAT_TOLERANCE = 1e-4  # metres: float32 coordinates for the PCD export where they keep the points this close


def pcl_ready(scan: Scan, seg: Segmentation) -> Scan:
    """The cloud for the PCD export, as PCL reads it: ``label`` the uint32 instance id (PCL's
    ``PointXYZL``/``PointXYZRGBL`` field; a ``label`` of the cloud's own becomes
    ``input_label``), and float32 coordinates where they stay within 0.1 mm of the originals
    (PCL's point types and Open3D's legacy reader take only float32 ones: double coordinates
    read as zeros there); a cloud that needs double keeps it, with a warning."""
    from dataclasses import replace

    extra = dict(scan.extra)
    if "label" in extra:
        own = "input_label"
        while own in extra:
            own = "input_" + own
        extra = {own if k == "label" else k: v for k, v in extra.items()}
    extra["label"] = np.maximum(seg.instance, 0).astype(np.uint32)
    xyz = scan.xyz
    if xyz.dtype != np.float32:
        single = xyz.astype(np.float32)
        finite = np.isfinite(xyz).all(axis=1)
        error = float(np.abs(single[finite] - xyz[finite]).max(initial=0.0))
        if error <= PCL_FLOAT_TOLERANCE:
            xyz = single
        else:  # the PCD writer warns of double coordinates
            log.info("%s: its coordinates need double precision (float32 would move points by up to %.3g m), "
                     "so the PCD keeps them double (or export --to las)", scan.source, error)
    return replace(scan, xyz=xyz, extra=extra)


def export_cloud(cloud: Labelled, to: str, out: Path, overwrite: bool = False,
                 label_map: Mapping[str, str] | None = None, color_by: str = "instance") -> Exported:
    """Write one labelled cloud as ``to``: the main output file and the instances it holds (every
    instance, except for ``scannet``, which leaves out classes without a ScanNet id)."""
    if to == "scannet":
        return write_scannet(cloud, out, overwrite, label_map)
    every = len(cloud.instance_ids())
    if to == "instances":
        return Exported(write_instances(cloud, out, overwrite), every)
    if to == "s3dis":
        return Exported(write_s3dis(cloud, out, overwrite, label_map), every)
    if to in ("las", "laz"):
        return Exported(write_las(cloud, out, overwrite, label_map, to), every)
    if to == "csv":
        return Exported(write_csv(cloud, out, overwrite), every)
    if to in ("pcd", "npz", "colored-ply"):
        return Exported(write_copy(cloud, out, overwrite, to, color_by), every)
    raise UsageError(f"unknown export format {to!r} (known: {', '.join(FORMATS)}, onnx, torchscript)")


def export_files(inputs: Sequence[str | Path], to: str, out_dir: Path | None = None, overwrite: bool = False,
                 label_map: Path | None = None, classes: Path | None = None, fields: str | None = None,
                 color_by: str = "instance") -> list[Path]:
    """Export every input (files, folders, globs); raises on the first failure (the CLI goes
    file by file with :func:`export_cloud` to carry on past bad files)."""
    if to not in FORMATS:
        raise UsageError(f"unknown export format {to!r} (known: {', '.join(FORMATS)})")
    mapping = parse_label_map(label_map) if label_map else None
    names = read_class_list(classes) if classes else None
    out = []
    warned: set[tuple[str, ...]] = set()
    for path in expand_labelled(inputs):
        cloud = load_labelled(path, names, fields)
        warn_unknown_label_map_keys(mapping, cloud.class_names, warned)
        out.append(export_cloud(cloud, to, out_dir or path.parent, overwrite, mapping, color_by).path)
    return out


def expand_labelled(inputs: Sequence[str | Path]) -> list[Path]:
    """Files as given; folders give their ``*.icm3d.ply`` files (segment's outputs: not the
    ``X.icm3d.<ext>`` of earlier exports, which would be exported again over their own names)."""
    from icm3d_cli.pipeline.batch import OUTPUT_MARKER, expand_inputs

    outputs = OUTPUT_MARKER + "ply"  # what segment writes
    found: list[Path] = []
    for item in inputs:
        if Path(str(item)).is_dir():
            found.extend(p for p in sorted(Path(str(item)).iterdir())
                         if p.is_file() and p.name.lower().endswith(outputs))
        else:
            found.extend(expand_inputs([item]))
    if not found:
        raise InputError(f"no labelled clouds found (a folder gives segment's *{outputs} outputs; "
                         "name other labelled files themselves)", ", ".join(map(str, inputs)))
    return found
