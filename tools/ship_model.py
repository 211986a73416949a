"""Copy a training checkpoint into a shipped model folder (weights + config, no optimizer state).

    .venv/bin/python tools/ship_model.py runs/indoor-synthetic/checkpoints/last models/indoor-synthetic \
        [--set candidates=votes] [--fp16]

``--set KEY=VALUE`` changes decoding defaults of the model config (score_threshold, nms_iou,
min_points, candidates, ...); architecture keys are refused because the weights would no longer
fit. ``--fp16`` stores the weights as float16 (half the size; widened to float32 when loaded).
The training metadata is kept, and the change is recorded in it.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from icm3d_cli.model.checkpoint import load_model, read_model_config, save_model

DECODING_KEYS = {"score_threshold", "mask_threshold", "min_points", "scan_min_points", "nms_iou", "nms", "max_candidates", "candidates",
                 "vote_radius", "centroid_box_margin", "centroid_objectness_shift", "stuff_classes"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("target", type=Path)
    parser.add_argument("--set", dest="sets", action="append", default=[])
    parser.add_argument("--fp16", action="store_true", help="store float16 weights")
    args = parser.parse_args()

    network, config = load_model(args.checkpoint)
    _, doc = read_model_config(args.checkpoint)
    changes = {}
    for text in args.sets:
        key, _, raw = text.partition("=")
        if key not in DECODING_KEYS:
            raise SystemExit(f"--set {key}: only decoding settings can change ({', '.join(sorted(DECODING_KEYS))})")
        try:
            changes[key] = json.loads(raw)
        except ValueError:
            changes[key] = raw  # a bare word: votes, greedy, ...
    try:
        config = config.replace(**changes)
        config.stuff_ids()  # stuff_classes must name classes of the model
    except ValueError as exc:  # ConfigError
        raise SystemExit(f"--set: {exc}") from None
    metadata = dict(doc.get("metadata", {}))
    if changes:
        metadata["shipped_with"] = changes
    tmp = args.target.with_name(args.target.name + ".new")
    shutil.rmtree(tmp, ignore_errors=True)
    save_model(tmp, network, config, metadata, weights_dtype="float16" if args.fp16 else "float32")
    card = args.target / "README.md"
    if card.is_file():  # keep the model card
        shutil.copy2(card, tmp / "README.md")
    shutil.rmtree(args.target, ignore_errors=True)
    tmp.rename(args.target)
    print(f"wrote {args.target} ({sum(p.stat().st_size for p in args.target.iterdir()) / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
