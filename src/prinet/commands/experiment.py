"""prinet experiment: reproduce an experiment of the paper's section V (or all of them, with a report)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from prinet.commands.options import (
    above,
    add_hardware_arguments,
    hardware_from,
    non_negative,
    positive,
    steps,
)

NAMES = ("input", "fusion", "splat", "ib-noise", "data-volume", "rate", "split", "classify")
HELP = "run a paper experiment (Figs. 2-5, Table II, rate, split, classify) or all of them with a computed report"
EXAMPLES = """
  prinet experiment all --profile quick --out exp --dry-run      # the distinct runs and the estimated time
  prinet experiment all --profile quick --out exp                # everything, then exp/report.md (resumable)
  prinet experiment fusion --profile quick --out exp --seeds 3   # Fig. 3 only (shares runs with input)
  prinet experiment fusion --out /tmp/x --sequences 12 --duration 3 --max-steps 20 --seeds 1  # a smoke run
  prinet experiment all --profile paper --cache cache/paper --out exp-paper --accelerator gpu --devices 4
  prinet experiment all --out exp --plan-out exp/plan.json      # the runs as jobs (waves), data prepared
  prinet experiment run --plan exp/plan.json --index 3          # one array task: train run 3 only
  prinet experiment all --out exp --gather                      # figures + report from what has finished
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "name",
        choices=[*NAMES, "all", "run"],
        help="the experiment, or all (then report.md), or run (one task of a --plan-out plan)",
    )
    p.add_argument("--profile", choices=["quick", "paper"], default="quick", help="default quick")
    p.add_argument("--out", help="output folder: data, runs, NAME/ results, report.md (not with run)")
    p.add_argument(
        "--seeds",
        type=positive,
        help="seeds of every experiment (default: 3 for input and fusion, 2 for split, 1 for the k and "
        "beta sweeps)",
    )
    p.add_argument("--split-seeds", type=positive, help="seeds of the split experiment")
    p.add_argument("--sweep-seeds", type=positive, help="seeds of the sweeps (splat, ib-noise, rate)")
    p.add_argument("--cache", help="an existing cache to train on (required by --profile paper)")
    p.add_argument("--sequences", type=positive, help="simulated quick flights (default 120)")
    p.add_argument("--duration", type=above(0.0), help="seconds per simulated flight (default 6)")
    p.add_argument(
        "--max-steps",
        type=steps,
        help="override the profile's steps per stage (small test runs "
        "only: the results are then not the recipe's)",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="print the distinct runs and the estimated time; train nothing",
    )
    p.add_argument(
        "--reference",
        metavar="FILE",
        help="--dry-run: estimate on the device this file was measured on (bench/model.py --reference FILE)",
    )
    jobs = p.add_argument_group("experiments as jobs (a cluster's array tasks; docs/experiments.md)")
    jobs.add_argument(
        "--plan-out",
        metavar="FILE",
        help="prepare the data, write the distinct runs with their dependencies and waves to FILE, train nothing",
    )
    jobs.add_argument("--plan", metavar="FILE", help="run: the plan written by --plan-out")
    jobs.add_argument("--index", type=non_negative, help="run: the task (run) of the plan to train")
    jobs.add_argument(
        "--gather",
        action="store_true",
        help="write the figures and report.md from the finished runs, name the missing ones; train nothing",
    )
    p.add_argument(
        "--workers", type=positive, default=2, help="processes for simulate/preprocess (default 2)"
    )
    add_hardware_arguments(p)


def kept(args: argparse.Namespace) -> str:
    return (
        f"finished runs and experiments are kept in {args.out}; the same command continues (finished runs "
        "are reused, a killed run resumes from its last.ckpt)"
    )


def settings_from(args: argparse.Namespace):
    import dataclasses

    from prinet.experiments.runner import QUICK, Settings

    if args.profile == "paper" and not args.cache:
        raise ValueError(
            "--profile paper: give --cache, a cache built with `prinet preprocess --profile paper`"
        )
    seeds = args.seeds or QUICK.seeds
    sweep = args.sweep_seeds or args.seeds or QUICK.sweep_seeds
    split = args.split_seeds or args.seeds or QUICK.split_seeds
    changes = {
        "profile": args.profile,
        "seeds": seeds,
        "sweep_seeds": sweep,
        "split_seeds": split,
        "max_steps": args.max_steps,
        "cache": Path(args.cache) if args.cache else None,
        "hardware": hardware_from(args),
        "workers": args.workers,
        "progress": not args.no_progress,
    }
    if args.sequences:
        changes["sequences"] = args.sequences
    if args.duration:
        changes["duration_s"] = args.duration
    return dataclasses.replace(Settings(), **changes)


def run(args: argparse.Namespace) -> int:
    from prinet.experiments import ORDER, run_all, run_experiment
    from prinet.experiments.plan import describe_plan
    from prinet.experiments.runner import cache_path, open_store
    from prinet.train.trainer import quiet_lightning_logs

    quiet_lightning_logs(getattr(args, "debug", False))
    usage = usage_error(args)
    if usage:  # bad usage: exit 2, one line, before anything is written
        print(f"prinet experiment: error: {usage}", file=sys.stderr)
        return 2
    if args.name == "run":
        from prinet.experiments.jobs import read_plan, run_task

        print(f"task {args.index}: {run_task(read_plan(args.plan), args.index, hardware_from(args))}")
        return 0
    settings = settings_from(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    names = list(ORDER) if args.name == "all" else [args.name]
    if args.dry_run:
        ready = (cache_path(out, settings) / "manifest.json").is_file()
        from prinet.experiments.plan import read_reference

        reference = read_reference(args.reference) if args.reference else None
        text, _ = describe_plan(names, settings, open_store(out, settings), ready, reference)
        print(f"prinet experiment {args.name} --profile {args.profile}: plan")
        print(text)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    if args.plan_out:
        return write_plan_file(args, names, settings, out)
    if args.gather:
        from prinet.experiments import gather

        report, missing = gather(out, settings, tuple(names))
        print(f"report: {report}")
        for name, keys in missing.items():
            print(f"not gathered: {name} ({len(keys)} runs unfinished: {', '.join(keys)})")
        return 1 if missing else 0
    if args.name == "all":
        print(f"report: {run_all(out, settings)}")
    else:
        run_experiment(args.name, out, settings)
        print(f"results: {out / args.name} (metrics.json, summary.md, figures)")
    return 0


def usage_error(args: argparse.Namespace) -> str | None:
    """What is wrong with the command line, in one line, or ``None``."""
    if args.name == "run":
        if args.plan is None or args.index is None:
            return "run needs --plan FILE (written by --plan-out) and --index I"
        return None
    if args.plan is not None or args.index is not None:
        return "--plan and --index belong to `prinet experiment run`"
    if not args.out:
        return "the following arguments are required: --out"
    if args.profile == "paper" and not args.cache:
        return (
            "--profile paper needs --cache, a cache built with `prinet preprocess --profile paper` (only the "
            "quick profile simulates its own data)"
        )
    if args.reference and not args.dry_run:
        return "--reference belongs to --dry-run (the plan's time estimate)"
    if sum(map(bool, (args.dry_run, args.plan_out, args.gather))) > 1:
        return "--dry-run, --plan-out and --gather exclude each other"
    return None


def write_plan_file(args: argparse.Namespace, names: list[str], settings, out: Path) -> int:
    """``--plan-out``: the data prepared, then the plan; prints its tasks by wave and the next commands."""
    from prinet.experiments.jobs import write_plan
    from prinet.experiments.runner import open_store, prepare_data

    store = open_store(out, settings, prepare_data(out, settings))
    tasks = write_plan(args.plan_out, names, settings, out, store)
    print(f"plan: {args.plan_out} ({len(tasks)} runs)")
    for wave in sorted({t.wave for t in tasks}):
        indices = [t.index for t in tasks if t.wave == wave]
        print(f"  wave {wave}: tasks {','.join(map(str, indices))}")
    print(
        f"then: prinet experiment run --plan {args.plan_out} --index I, one per task, each wave after the last;"
    )
    print("      then this command with --gather in place of --plan-out (figures and report.md)")
    return 0
