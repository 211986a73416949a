"""Whitespace-separated numbers in text files (ASCII PCD and PLY bodies), parsed a chunk of lines
at a time with NumPy's C parser, with messages that name the first bad row."""

from __future__ import annotations

import numpy as np


def parse_numbers(text: bytes) -> np.ndarray | None:
    """Every whitespace-separated number of ``text`` (float64), or None if one is not a number
    (older NumPy warns and stops where newer raises: both are None here)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            return np.fromstring(text.decode("ascii", errors="replace"), dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None


def bad_row_message(raw: list[bytes], before: int) -> str:
    block = [line for line in raw if line.strip()]
    for i, line in enumerate(block):
        values = parse_numbers(line)
        if values is None or values.size != len(line.split()):
            shown = line.decode("ascii", errors="replace").strip()[:60]
            return f"data row {before + i + 1} holds a value that is not a number: {shown!r}"
    return f"data rows {before + 1}-{before + len(block)} hold a value that is not a number"


def values_per_line(text: bytes) -> np.ndarray:
    """Whitespace-separated values on each line of ``text`` (``\\n`` ends a line), counted at once."""
    data = np.frombuffer(text, np.uint8)
    newline = data == ord("\n")
    blank = newline | np.isin(data, np.frombuffer(b" \t\r\v\f", np.uint8))
    starts = ~blank & np.concatenate(([True], blank[:-1]))  # the first byte of each value
    line = np.cumsum(newline) - newline  # each byte's line (a newline ends its own)
    return np.bincount(line[starts], minlength=int(newline.sum()) + 1)


def number_format(values: np.ndarray) -> str:
    """The printf format that gives a column's values back exactly: 9 significant digits for
    float32, 17 for float64, integers as integers."""
    if values.dtype.kind == "f":
        return "%.17g" if values.dtype.itemsize > 4 else "%.9g"
    return "%d"


def write_rows(f, columns: list[np.ndarray], chunk: int = 200_000) -> None:
    """One line per point of ``columns`` (1-D, equal lengths) to the binary file ``f``, each value
    printed exactly (:func:`number_format`)."""
    line = " ".join(number_format(v) for v in columns) + "\n"
    n = len(columns[0]) if columns else 0
    for start in range(0, n, chunk):
        rows = zip(*(v[start:start + chunk].tolist() for v in columns))
        f.write("".join(line % row for row in rows).encode("ascii"))


def number_rows(raw: list[bytes], width: int, before: int, path, noun: str = "data row") -> np.ndarray:
    """The lines ``raw`` (blank ones skipped) as a float64 ``(rows, width)`` table; a line of
    another width or with a value that is not a number is an input error naming it (``before``:
    the rows read so far, for its number)."""
    from icm3d_cli.errors import InputError

    text = b"".join(raw)
    counts = values_per_line(text)
    counts = counts[counts > 0]
    wrong = np.flatnonzero(counts != width)
    if len(wrong):
        raise InputError(f"{noun} {before + int(wrong[0]) + 1} holds {int(counts[wrong[0]])} values, not "
                         f"{width} (truncated or malformed)", path)
    values = parse_numbers(text)
    if values is None or values.size != len(counts) * width:
        raise InputError(bad_row_message(raw, before), path)
    return values.reshape(-1, width)


def whole_numbers(values: np.ndarray, dtype: np.dtype, name: str, path) -> np.ndarray:
    """Parsed ``values`` as the integer ``dtype`` they are declared in; nan, a fraction or a value
    out of its range is an input error naming the field."""
    from icm3d_cli.errors import InputError

    info = np.iinfo(dtype)
    whole = np.isfinite(values) & (values == np.round(values)) & (values >= info.min) & (values <= info.max)
    if not whole.all():
        raise InputError(f"field {name} ({np.dtype(dtype)}) holds {float(values[~whole].flat[0]):g}, not a whole "
                         "number of its type", path)
    return values.astype(dtype)
