"""prinet preprocess: dataset folder -> training cache."""

from __future__ import annotations

import argparse
import json

from prinet.commands.options import positive

HELP = "rectify, detect, crop and splat a dataset into a training cache (shards + manifest.json)"
EXAMPLES = """
  prinet preprocess --data data/quick --out cache/quick --profile quick
  prinet preprocess --data /mmaud --out cache/paper --profile paper --detector onnx:yolov7.onnx --workers 2
  prinet preprocess --data data/quick --out cache/q --config my_cache.yaml   # a CacheConfig YAML (strict keys)
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="dataset root (MMAUD layout + calib.yaml)")
    p.add_argument("--out", required=True, help="cache folder (created; finished shards are reused)")
    p.add_argument(
        "--profile", choices=["quick", "paper"], default="quick", help="crop/depth sizes (default quick)"
    )
    p.add_argument("--config", help="CacheConfig YAML overriding the profile entirely")
    p.add_argument("--detector", help="truth (simulator boxes) or onnx:PATH (a YOLOv7 export)")
    p.add_argument("--workers", type=positive, default=2, help="processes (default 2)")
    p.add_argument("--strict", action="store_true", help="stop at the first sample that would be skipped")
    p.add_argument(
        "--keep-no-points",
        action="store_true",
        help="keep samples whose depth view holds no LiDAR point (empty depth view, n_points = 0)",
    )
    p.add_argument("--skip-bad", action="store_true", help="skip files whose names do not parse (counted)")
    p.add_argument("--no-progress", action="store_true")


def kept(args: argparse.Namespace) -> str:
    return f"finished shards are kept in {args.out}; the same command continues from them"


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from prinet.config import load_yaml
    from prinet.preprocess.build import build_cache
    from prinet.preprocess.cache import CacheConfig
    from prinet.profiles import cache_profile

    config = load_yaml(CacheConfig, args.config) if args.config else cache_profile(args.profile)
    if args.detector:
        config = dataclasses.replace(config, detector=config.detector.parse(args.detector))
    if args.keep_no_points:
        config = dataclasses.replace(config, sample=dataclasses.replace(config.sample, require_points=False))
    manifest = build_cache(
        args.data,
        args.out,
        config,
        workers=args.workers,
        strict=args.strict,
        skip_bad=args.skip_bad,
        progress=not args.no_progress,
    )
    counts = manifest["counts"]
    print(
        json.dumps(
            {
                "cache": args.out,
                "samples": counts["samples"],
                "paired_frames": counts["paired_frames"],
                "skipped": counts["skipped"],
                "config_hash": manifest["config_hash"],
            }
        )
    )
    return 0
