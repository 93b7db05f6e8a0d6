"""prinet preprocess: dataset folder -> training cache."""

from __future__ import annotations

import argparse
import json

from prinet.commands.options import positive, share

HELP = "rectify, detect, crop and splat a dataset into a training cache (shards + manifest.json)"
EXAMPLES = """
  prinet preprocess --data data/quick --out cache/quick --profile quick
  prinet preprocess --data /mmaud --out cache/paper --profile paper --detector onnx:yolov7.onnx --workers 2
  prinet preprocess --data data/quick --out cache/q --config my_cache.yaml   # a CacheConfig YAML (strict keys)
  prinet preprocess --data /mmaud --out cache/p --profile paper --shard $SLURM_ARRAY_TASK_ID/8   # --array=1-8
  prinet preprocess --data /mmaud --out cache/p --profile paper --finalize    # after all 8 shares: manifest.json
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
    points = p.add_mutually_exclusive_group()
    points.add_argument(
        "--require-points",
        action="store_true",
        help="skip samples whose depth view holds no LiDAR point (default: keep them, empty view, n_points = 0)",
    )
    points.add_argument(
        "--keep-no-points", action="store_true", help="keep them (the default; kept for old scripts)"
    )
    p.add_argument("--skip-bad", action="store_true", help="skip files whose names do not parse (counted)")
    p.add_argument("--no-progress", action="store_true")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--shard",
        type=share,
        metavar="I/N",
        help="only share I of N (1-based) of the sequences, for a cluster's array jobs: writes its shards and "
        "parts/part-I-of-N.json, no manifest",
    )
    mode.add_argument(
        "--finalize",
        action="store_true",
        help="after all N shares: check their parts and shards, write manifest.json (same options as the shares)",
    )


def kept(args: argparse.Namespace) -> str:
    return f"finished shards are kept in {args.out}; the same command continues from them"


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from prinet.config import load_yaml
    from prinet.preprocess.build import build_cache
    from prinet.preprocess.cache import CacheConfig
    from prinet.preprocess.shares import build_share, finalize_cache
    from prinet.profiles import cache_profile

    config = load_yaml(CacheConfig, args.config) if args.config else cache_profile(args.profile)
    if args.detector:
        config = dataclasses.replace(config, detector=config.detector.parse(args.detector))
    if args.require_points or args.keep_no_points:
        keep = dataclasses.replace(config.sample, require_points=bool(args.require_points))
        config = dataclasses.replace(config, sample=keep)
    common = dict(
        workers=args.workers, strict=args.strict, skip_bad=args.skip_bad, progress=not args.no_progress
    )
    if args.shard:
        part = build_share(args.data, args.out, config, args.shard, **common)
        index, count = part["share"]
        print(
            json.dumps(
                {
                    "cache": args.out,
                    "share": f"{index}/{count}",
                    "sequences": len(part["sequences"]),
                    "samples": part["samples"],
                    "paired_frames": part["paired_frames"],
                    "config_hash": part["config_hash"],
                }
            )
        )
        return 0
    if args.finalize:
        manifest = finalize_cache(args.data, args.out, config, skip_bad=args.skip_bad)
    else:
        manifest = build_cache(args.data, args.out, config, **common)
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
