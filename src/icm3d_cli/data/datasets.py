"""Datasets for training and evaluation, opened from a spec string, and train/val splits by room.

Specs (``KIND:ARGUMENT``):

- ``synthetic:indoor`` / ``synthetic:tabletop`` (optionally ``:COUNT``, default 64, then
  ``:KEY=VALUE,...`` generator settings from SYNTHETIC_OPTIONS, e.g.
  ``synthetic:indoor:64:furniture_per_m2=2``): generated scans (:mod:`icm3d_cli.data.synthetic`);
  each scan is its own room.
- ``scannet:PATH``: ScanNet v2, preprocessed ``*_vert.npy`` files or the original release layout
  (:mod:`icm3d_cli.data.scannet`); 20 classes; rooms ``sceneXXXX``.
- ``s3dis:PATH``: S3DIS ``Area_N/<room>/Annotations`` (:mod:`icm3d_cli.data.s3dis`); 13 classes.
- ``folder:PATH``: the user's labelled PLY/NPZ files (:mod:`icm3d_cli.data.folder`).

A :class:`Dataset` lists its scans without reading them; ``load()`` of a :class:`SceneRef` reads
one. Splits keep all scans of a room together (scene0000_00, _01, _02 are one room), so
validation never sees a room that training saw.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from icm3d_cli.data import folder as folder_data
from icm3d_cli.data import s3dis, scannet
from icm3d_cli.data.classes import INDOOR_CLASSES, INDOOR_STUFF, S3DIS_CLASSES, SCANNET20_CLASSES, SCANNET_STUFF, TABLETOP_CLASSES, TABLETOP_STUFF
from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.scan import Scan

KINDS = ("synthetic", "scannet", "s3dis", "folder")
SPEC_HELP = "synthetic:indoor, synthetic:tabletop, scannet:PATH, s3dis:PATH or folder:PATH"
DEFAULT_SYNTHETIC_COUNT = 64


@dataclass(frozen=True)
class SceneRef:
    """One scan of a dataset: its name, the room it shows, and how to read it."""

    name: str
    room: str
    load: Callable[[], Scan] = field(compare=False, repr=False)


@dataclass(frozen=True)
class Dataset:
    """Named scans with one class list. ``stuff``: classes annotated as instances but not scored
    by the dataset's instance benchmark (ScanNet: wall, floor)."""

    spec: str
    class_names: tuple[str, ...]
    scenes: tuple[SceneRef, ...]
    stuff: frozenset[str] = frozenset()

    def __len__(self) -> int:
        return len(self.scenes)

    def __iter__(self) -> Iterator[Scan]:
        for ref in self.scenes:
            yield ref.load()

    @property
    def rooms(self) -> list[str]:
        return sorted({s.room for s in self.scenes})

    def scenes_in(self, rooms: Collection[str]) -> tuple[SceneRef, ...]:
        """The scans whose room is one of ``rooms`` or starts with one of them (all if empty)."""
        return tuple(s for s in self.scenes if not rooms or any(s.room == r or s.room.startswith(r) for r in rooms))

    def subset(self, rooms: Collection[str]) -> "Dataset":
        keep = set(rooms)
        return Dataset(self.spec, self.class_names, tuple(s for s in self.scenes if s.room in keep), self.stuff)


def _matches(room: str, pattern: str) -> bool:
    return room == pattern or room.startswith(pattern.rstrip("/") + "/")


def split_by_room(dataset: Dataset, val_fraction: float = 0.2, seed: int = 0, val_rooms: Collection[str] | None = None) -> tuple[Dataset, Dataset]:
    """``(train, val)`` with every room wholly on one side.

    ``val_rooms`` (room names, or prefixes such as ``Area_5`` for S3DIS) picks the validation
    rooms explicitly; otherwise ``round(val_fraction * rooms)`` rooms (at least one when there
    are two or more and ``val_fraction > 0``) are chosen by a seeded hash of their names, so the
    choice is stable across machines and adding rooms moves few of the others.
    """
    rooms = dataset.rooms
    if val_rooms is not None:
        val = [r for r in rooms if any(_matches(r, p) for p in val_rooms)]
        unknown = [p for p in val_rooms if not any(_matches(r, p) for r in rooms)]
        if unknown:
            raise UsageError(f"validation rooms not in {dataset.spec}: {', '.join(unknown)}")
    else:
        if not 0.0 <= val_fraction < 1.0:
            raise UsageError(f"the validation fraction must be in [0, 1), got {val_fraction}")
        count = round(val_fraction * len(rooms))
        if val_fraction > 0 and len(rooms) >= 2:
            count = min(max(count, 1), len(rooms) - 1)
        ranked = sorted(rooms, key=lambda r: (zlib.crc32(f"{seed}:{r}".encode()), r))
        val = ranked[:count]
    val_set = set(val)
    return dataset.subset([r for r in rooms if r not in val_set]), dataset.subset(val_set)


# generator settings a synthetic spec may carry (``:KEY=VALUE,...``), per kind, with their type
SYNTHETIC_OPTIONS: dict[str, dict[str, type]] = {
    "indoor": {"furniture_per_m2": float, "matched_colours": float, "partial_height": float, "num_points": int,
               "clutter": float},
    "tabletop": {"num_points": int},
}


def synthetic_settings(kind: str, text: str, where: str) -> dict[str, float | int]:
    """Generator settings ``KEY=VALUE,...`` for ``kind`` (keys and types from SYNTHETIC_OPTIONS),
    checked; ``where`` names their source in error messages (a dataset spec, a CLI option)."""
    allowed = SYNTHETIC_OPTIONS[kind]
    options: dict[str, float | int] = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        if not sep or key not in allowed:
            raise UsageError(f"{where}: unknown synthetic {kind} setting {item!r} "
                             f"(known: {', '.join(f'{k}=VALUE' for k in allowed)})")
        try:
            number = allowed[key](value)
        except ValueError:
            raise UsageError(f"{where}: {key} must be a {allowed[key].__name__}, got {value!r}") from None
        if not number >= 0 or (key == "num_points" and number < 1):
            raise UsageError(f"{where}: {key} must be positive, got {value!r}")
        if key in ("matched_colours", "partial_height") and number > 1:
            raise UsageError(f"{where}: {key} is a probability, in [0, 1]; got {value!r}")
        options[key] = number
    return options


def _synthetic(argument: str, spec: str, seed: int) -> Dataset:
    from icm3d_cli.data.synthetic import generate_scan

    kind, _, rest = argument.partition(":")
    if kind not in ("indoor", "tabletop"):
        raise UsageError(f"dataset spec {spec!r}: unknown synthetic kind {kind!r} (expected indoor or tabletop)")
    count_text, _, options_text = rest.partition(":")
    count = DEFAULT_SYNTHETIC_COUNT
    if count_text:
        if not count_text.isdigit() or int(count_text) < 1:
            raise UsageError(f"dataset spec {spec!r}: the scan count must be a positive integer, got {count_text!r}")
        count = int(count_text)
    options = synthetic_settings(kind, options_text, f"dataset spec {spec!r}")
    scenes = tuple(
        SceneRef(f"synthetic-{kind}-{seed}-{i:05d}", f"synthetic-{kind}-{seed}-{i:05d}", partial(generate_scan, kind, seed, i, **options))
        for i in range(count)
    )
    names, stuff = (INDOOR_CLASSES, INDOOR_STUFF) if kind == "indoor" else (TABLETOP_CLASSES, TABLETOP_STUFF)
    return Dataset(spec, names, scenes, stuff)


def _scannet(path: Path, spec: str) -> Dataset:
    pre = scannet.preprocessed_scenes(path)
    if pre:
        scenes = tuple(SceneRef(s, scannet.room_of(s), partial(scannet.load_preprocessed, path, s)) for s in pre)
        return Dataset(spec, SCANNET20_CLASSES, scenes, SCANNET_STUFF)
    original = scannet.original_scenes(path)
    if not original:
        raise UsageError(f"dataset spec {spec!r}: no ScanNet scans in {path} (expected *_vert.npy files or <scene>/<scene>_vh_clean_2.ply folders)")
    table = scannet.find_label_table(path)
    if table is None:
        raise InputError(f"no {scannet.LABEL_TABLE} in the folder or above it (it maps ScanNet labels to NYU40)", path)
    labels = scannet.read_label_table(table)
    scenes = tuple(SceneRef(s, scannet.room_of(s), partial(scannet.load_original, d, labels)) for s, d in original.items())
    return Dataset(spec, SCANNET20_CLASSES, scenes, SCANNET_STUFF)


def _s3dis(path: Path, spec: str) -> Dataset:
    found = s3dis.rooms(path)
    if not found:
        raise UsageError(f"dataset spec {spec!r}: no S3DIS rooms in {path} (expected Area_N/<room>/Annotations/)")
    scenes = tuple(SceneRef(name, name, partial(s3dis.load_room, d)) for name, d in found.items())
    return Dataset(spec, S3DIS_CLASSES, scenes)


def _folder(path: Path, spec: str) -> Dataset:
    files = folder_data.scan_files(path)
    if not files:
        raise UsageError(f"dataset spec {spec!r}: no labelled scans ({', '.join(folder_data.SUFFIXES)}) in {path}")
    names = folder_data.class_names(path, files)
    scenes = tuple(
        SceneRef(f.relative_to(path).with_suffix("").as_posix(), folder_data.room_of(path, f), partial(folder_data.load_labelled, f, names))
        for f in files
    )
    return Dataset(spec, tuple(names), scenes)


def open_dataset(spec: str, seed: int = 0) -> Dataset:
    """The dataset a spec names (see the module docstring). ``seed`` picks the synthetic scans.

    Raises :class:`UsageError` for a malformed spec, an unknown kind or a path that does not
    exist or holds no scans of that kind.
    """
    kind, sep, argument = spec.partition(":")
    if not sep or not argument:
        hint = f" (a folder of labelled scans: folder:{spec})" if Path(spec).is_dir() else ""
        raise UsageError(f"dataset spec {spec!r} needs the form KIND:ARGUMENT{hint}, e.g. {SPEC_HELP}")
    if kind not in KINDS:
        raise UsageError(f"dataset spec {spec!r}: unknown kind {kind!r} (expected {SPEC_HELP})")
    if kind == "synthetic":
        return _synthetic(argument, spec, seed)
    path = Path(argument).expanduser()
    if not path.is_dir():
        raise UsageError(f"dataset spec {spec!r}: {path} is not a folder" if path.exists() else f"dataset spec {spec!r}: no such folder {path}")
    return {"scannet": _scannet, "s3dis": _s3dis, "folder": _folder}[kind](path, spec)
