"""prinet train: a cache + a model name -> a run directory (checkpoints, config, metrics)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from prinet.commands.options import (
    add_hardware_arguments,
    finite,
    fraction,
    hardware_from,
    non_negative,
    positive,
    steps,
)

HELP = "train a model variant on a cache (Lightning; early stopping, two-stage, cross-validation, DDP)"
EXAMPLES = """
  prinet train --cache cache/quick --model image_only --out runs/image
  prinet train --cache cache/quick --model prinet --out runs/prinet --init-from image=runs/image depth=runs/depth
  prinet train --cache cache/quick --model prinet --out runs/prinet2 --stages auto    # stage 1 trained first
  prinet train --cache cache/quick --model prinet --out runs/cv --cv 5                # every fold, best picked
  prinet train --cache cache/quick --model prinet --out runs/prinet --resume          # continue from last.ckpt
  prinet train --cache cache/paper --model prinet --out runs/p --accelerator gpu --devices 4 --strategy ddp
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cache", required=True, help="cache folder written by `prinet preprocess`")
    p.add_argument("--model", required=True, help="registered variant (prinet, image_only, depth_only, ...)")
    p.add_argument(
        "--out", required=True, help="run directory (refused if it holds a run, see --resume/--force)"
    )
    p.add_argument(
        "--profile",
        choices=["quick", "paper"],
        help="the profile's model and training configs (input sizes always come from the cache; default: the "
        "defaults, i.e. quick's)",
    )
    p.add_argument("--latent-dim", type=positive, help="k, the bottleneck width (default 32)")
    p.add_argument("--model-config", help="ModelConfig YAML (strict keys) instead of --profile")
    p.add_argument("--config", help="TrainConfig YAML (strict keys); the options below override it")
    p.add_argument("--init-from", nargs="+", metavar="ROLE=RUN", help="stage-1 encoders: image=RUN depth=RUN")
    p.add_argument(
        "--stages",
        choices=["auto", "one"],
        default="one",
        help="auto: train the Image Only / Depth Only stage first for fusion models (default one)",
    )
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--cv", type=positive, metavar="K", help="train all K folds, report mean ± std, pick the best"
    )
    group.add_argument("--fold", type=non_negative, metavar="I", help="train fold I of --folds (default 0)")
    p.add_argument(
        "--folds", type=positive, metavar="K", help="number of folds of the training part (default 5)"
    )
    p.add_argument("--resume", action="store_true", help="continue a killed run from last.ckpt")
    p.add_argument("--force", action="store_true", help="delete an existing run in --out first")
    for name, tp in (
        ("max-epochs", positive),
        ("max-steps", steps),
        ("patience", positive),
        ("batch-size", positive),
        ("lr-new", finite),
        ("lr-encoder", finite),
        ("beta", finite),
        ("class-steps", non_negative),
        ("crop-epochs", non_negative),
        ("seed", non_negative),
        ("num-workers", non_negative),
        ("point-dropout", fraction),
        ("fusion-point-dropout", fraction),
        ("occlusion", fraction),
        ("fusion-occlusion", fraction),
        ("fusion-max-steps", steps),
    ):
        p.add_argument(f"--{name}", type=tp, help=f"TrainConfig.{name.replace('-', '_')}")
    p.add_argument(
        "--target", choices=["ray", "lidar"], help="TrainConfig.target (default ray; lidar: the paper's)"
    )
    p.add_argument("--optimizer", choices=["adamw", "adam"], help="TrainConfig.optimizer (default adamw)")
    p.add_argument(
        "--freeze-copied",
        action=argparse.BooleanOptionalAction,
        help="TrainConfig.freeze_copied: stage 2 keeps the modules copied from the stage-1 runs fixed",
    )
    p.add_argument(
        "--empty-views",
        action=argparse.BooleanOptionalAction,
        help="TrainConfig.empty_views: train and validate every model on the samples without a LiDAR point "
        "too / no model (default: the models that read an image)",
    )
    p.add_argument(
        "--split-by",
        choices=["sequence", "frame"],
        help="TrainConfig.split_by: hold out whole flights (sequence, default) or random frames (frame: "
        "near-duplicate neighbours land in train and test; flatters every model)",
    )
    p.add_argument(
        "--schedule", choices=["onecycle", "constant"], help="TrainConfig.schedule (default onecycle)"
    )
    p.add_argument("--pretrained", help="ResNet18 weights: imagenet or a state-dict path (default none)")
    add_hardware_arguments(p)


def kept(args: argparse.Namespace) -> str:
    lasts = sorted(Path(args.out).rglob("last.ckpt"), key=lambda p: p.stat().st_mtime)
    if not lasts:
        return f"no checkpoint yet (before the first validation); the same options with --resume start {args.out}"
    return f"kept {lasts[-1]} (and finished stages, folds); the same options with --resume continue from it"


def parse_init_from(items: list[str] | None) -> dict[str, str]:
    out = {}
    for item in items or []:
        role, sep, path = item.partition("=")
        if not sep or not role or not path:
            raise ValueError(f"--init-from: expected ROLE=RUN (image=... depth=...), found {item!r}")
        out[role] = path
    return out


def train_config_from(args: argparse.Namespace):
    import dataclasses

    from prinet.config import load_yaml
    from prinet.profiles import profile
    from prinet.train import TrainConfig

    if args.config:
        cfg = load_yaml(TrainConfig, args.config)
    else:
        cfg = profile(args.profile).train if args.profile else TrainConfig()
    names = (
        "max_epochs",
        "max_steps",
        "patience",
        "batch_size",
        "lr_new",
        "lr_encoder",
        "beta",
        "class_steps",
        "crop_epochs",
        "seed",
        "num_workers",
        "point_dropout",
        "fusion_point_dropout",
        "occlusion",
        "fusion_occlusion",
        "fusion_max_steps",
        "freeze_copied",
        "empty_views",
        "target",
        "optimizer",
        "schedule",
        "split_by",
    )
    changes = {n: getattr(args, n) for n in names if getattr(args, n) is not None}
    if args.cv is not None:
        changes["n_folds"] = args.cv
    elif args.folds is not None:
        changes["n_folds"] = args.folds
    return dataclasses.replace(cfg, **changes)


def run(args: argparse.Namespace) -> int:
    from prinet.config import load_yaml
    from prinet.models import ModelConfig
    from prinet.profiles import model_profile
    from prinet.train import RunRequest, fit_cv, fit_run, fit_stages
    from prinet.train.stages import fusion_train
    from prinet.train.trainer import quiet_lightning_logs

    quiet_lightning_logs(getattr(args, "debug", False))

    overrides = {
        k: v for k, v in (("latent_dim", args.latent_dim), ("pretrained", args.pretrained)) if v is not None
    }
    if args.model_config:
        base = load_yaml(ModelConfig, args.model_config)
    else:
        base = model_profile(args.profile) if args.profile else None
    init_from = parse_init_from(args.init_from)
    if init_from and args.stages == "auto":
        raise ValueError("--init-from and --stages auto both choose the stage-1 encoders; give one")
    train = train_config_from(args)
    if init_from:  # a stage-2 run by hand: the point dropout of `--stages auto`'s stage 2
        pairs = (
            ("point_dropout", "fusion_point_dropout"),
            ("occlusion", "fusion_occlusion"),
            ("max_steps", "fusion_max_steps"),
        )
        for stage1, stage2 in pairs:
            if getattr(args, stage1) is not None:
                flag, flag2 = (f"--{name.replace('_', '-')}" for name in (stage1, stage2))
                raise ValueError(f"{flag} is stage 1's; a run with --init-from is stage 2 and takes {flag2}")
        train = fusion_train(train)
    hardware = hardware_from(args)
    request = RunRequest(
        args.cache,
        args.model,
        base,
        overrides,
        train,
        fold=args.fold or 0,
        init_from=init_from,
        hardware=hardware,
        resume=args.resume,
        force=args.force,
        progress=not args.no_progress,
    )
    if args.cv is not None:
        summary = fit_cv(args.out, request, stages=args.stages == "auto")
        for key, s in summary["val_summary"].items():
            print(f"{key:>18s}  {s['mean']:.4f} ± {s['std']:.4f}  (n={s['n']})")
    elif args.stages == "auto":
        summary = fit_stages(args.out, request)
    else:
        summary = fit_run(args.out, request)
    brief = {
        k: summary[k] for k in ("model", "best_epoch", "best_val_loss", "epochs", "global_step", "wall_s")
    }
    print(
        json.dumps(
            {
                "run": args.out,
                **brief,
                "best_val_rmse_mean_m": summary["best_val_metrics"].get("val_rmse_mean_m"),
            }
        )
    )
    return 0
