"""Methods ICM-3D is compared with in ``bench/`` (the embed-and-cluster baseline lives in
``model`` as ``paradigm="embed"``, since it shares the backbone and the training loop)."""
