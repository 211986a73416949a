"""Reading and writing point clouds: PLY, PCD, NPY/NPZ, TXT/XYZ/CSV, LAS/LAZ, E57 (see registry)."""

from icm3d_cli.io.fields import FieldMap
from icm3d_cli.io.registry import FORMATS, format_of, is_point_cloud, read_scan, write_scan

__all__ = ["FORMATS", "FieldMap", "format_of", "is_point_cloud", "read_scan", "write_scan"]
