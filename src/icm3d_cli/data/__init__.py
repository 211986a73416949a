"""Data for training and evaluation: synthetic scans, dataset loaders, blocks.

- :mod:`.synthetic` — ``generate_scan`` / ``generate_scans``: labelled synthetic indoor rooms and
  tabletops (scenes in :mod:`.rooms`, :mod:`.tabletop`; parts in :mod:`.furniture`,
  :mod:`.meshes`; placement in :mod:`.scene`, :mod:`.footprints`; sensor in :mod:`.sensor`).
- :mod:`.datasets` — ``open_dataset(spec)`` and ``split_by_room``; loaders in :mod:`.scannet`,
  :mod:`.s3dis`, :mod:`.folder`; class lists and mappings in :mod:`.classes`.
- :mod:`.blocks` — ``BlockConfig``, ``tile`` (inference), ``BlockSampler`` (training).

Nothing is imported here, so ``import icm3d_cli.data`` stays cheap (Open3D loads only when rays
are cast).
"""
