"""The ICM-3D network, its targets, losses, decoding and model files.

Modules (import them directly; this package imports nothing, so ``import icm3d_cli.model`` stays
free of torch for the CLI's lazy imports):

- ``config``: :class:`ModelConfig` (frozen, typed; strict ``from_dict``), no torch.
- ``grid``: the cube grid of a block (numpy).
- ``neighbours``: FPS, ball query, 3-NN and cube-centre kNN with Open3D -> :class:`Neighbourhoods`.
- ``layers``, ``backbones`` (PointNet++ SSG, PointNet), ``heads``, ``network`` (:class:`ICM3DNetwork`,
  :func:`predict`, :func:`infer`).
- ``targets``, ``losses``, ``decode``, ``fold`` (BatchNorm folding, bf16 copies), ``checkpoint``
  (``save_model`` / ``load_model``), ``reference`` (naive versions for tests and benchmarks).
"""
