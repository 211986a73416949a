"""icm3d: instance segmentation of 3D point clouds with ICM-3D.

Importing the package is cheap: torch and open3d are imported only by the modules that need them.
"""

__version__ = "0.1.0"
