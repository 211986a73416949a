"""Class lists: ``classes.txt`` files, one class name per line in index order.

One reader for every command (training folders, ``evaluate``'s ground truth and ``--classes``,
``export --classes``), so a list means the same everywhere: blank lines and ``#`` comments
(whole lines or after a name) skipped, UTF-8 with or without a byte-order mark; an unreadable,
empty or repeating list is an input error.
"""

from __future__ import annotations

from pathlib import Path

from icm3d_cli.errors import InputError

CLASS_LIST_NAME = "classes.txt"  # a folder's class list, not a point cloud


def read_class_list(path: Path) -> list[str]:
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError("no such class list", path) from None
    except UnicodeDecodeError as e:
        raise InputError(f"the class list is not UTF-8 text ({e.reason} at byte {e.start})", path) from None
    except OSError as e:
        raise InputError(f"cannot read the class list ({e.strerror or e})", path) from None
    names = [line.split("#", 1)[0].strip() for line in text.splitlines()]
    names = [n for n in names if n]
    if not names:
        raise InputError("the class list names no class", path)
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise InputError(f"the class list names {', '.join(repeated)} twice", path)
    return names
