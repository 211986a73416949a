"""Writing E57 test files with any point prototype (pye57's own writer stores single-precision
cartesian coordinates only), through libE57Format's nodes."""

from __future__ import annotations

import numpy as np


def write_e57(path, scans: list[dict]) -> None:
    """Write ``scans``: each ``{"fields": {name: (kind, values)}, "pose": (quaternion wxyz,
    translation) or None, "colour_limits": (lo, hi) or None}``; ``kind`` is ``"double"``,
    ``"single"``, ``"int"`` (limits from the values) or ``("scaled", scale)``."""
    import pye57
    from pye57 import libe57

    e57 = pye57.E57(str(path), mode="w")
    imf = e57.image_file
    prefixes = {name.split(":")[0] for scan in scans for name in scan["fields"] if ":" in name}
    for prefix in sorted(prefixes):  # an extension's fields need its namespace declared
        uri = "http://www.libe57.org/E57_NOR_surface_normals.txt" if prefix == "nor" else f"http://example.org/{prefix}"
        imf.extensionsAdd(prefix, uri)
    for i, scan in enumerate(scans):
        node = libe57.StructureNode(imf)
        node.set("guid", libe57.StringNode(imf, f"{{scan-{i}}}"))
        node.set("name", libe57.StringNode(imf, f"scan {i}"))
        if scan.get("pose") is not None:
            q, t = scan["pose"]
            pose = libe57.StructureNode(imf)
            rotation, translation = libe57.StructureNode(imf), libe57.StructureNode(imf)
            for k, v in zip("wxyz", q):
                rotation.set(k, libe57.FloatNode(imf, float(v)))
            for k, v in zip("xyz", t):
                translation.set(k, libe57.FloatNode(imf, float(v)))
            pose.set("rotation", rotation)
            pose.set("translation", translation)
            node.set("pose", pose)
        if scan.get("colour_limits") is not None:
            lo, hi = scan["colour_limits"]
            limits = libe57.StructureNode(imf)
            for c in ("Red", "Green", "Blue"):
                limits.set(f"color{c}Minimum", libe57.IntegerNode(imf, lo))
                limits.set(f"color{c}Maximum", libe57.IntegerNode(imf, hi))
            node.set("colorLimits", limits)
        prototype = libe57.StructureNode(imf)
        arrays = {}
        for name, (kind, values) in scan["fields"].items():
            values = np.asarray(values)
            if kind == "double":
                prototype.set(name, libe57.FloatNode(imf, 0.0, libe57.FloatPrecision.E57_DOUBLE))
                arrays[name] = values.astype(np.float64)
            elif kind == "single":
                prototype.set(name, libe57.FloatNode(imf, float(values.min()), libe57.FloatPrecision.E57_SINGLE,
                                                     float(values.min()), float(values.max())))
                arrays[name] = values.astype(np.float32)
            elif kind == "int":
                lo, hi = int(values.min()), int(values.max())
                prototype.set(name, libe57.IntegerNode(imf, lo, lo, hi))
                arrays[name] = values.astype(np.longlong)  # "q": pye57 takes "l" for 32 bits
            else:
                scale = kind[1]
                lo, hi = float(values.min()), float(values.max())
                prototype.set(name, libe57.ScaledIntegerNode(imf, lo, lo, hi, scale, 0.0))
                arrays[name] = values.astype(np.float64)
        points = libe57.CompressedVectorNode(imf, prototype, libe57.VectorNode(imf, True))
        node.set("points", points)
        e57.data3d.append(node)
        buffers = libe57.VectorSourceDestBuffer()
        n = len(next(iter(arrays.values())))
        for name, values in arrays.items():
            buffers.append(libe57.SourceDestBuffer(imf, name, values, n, True, True))
        writer = points.writer(buffers)
        writer.write(n)
        writer.close()
    e57.close()
