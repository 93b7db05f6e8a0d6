"""``prinet inspect``: what is in a dataset folder (run it first on any MMAUD-layout folder)."""

from __future__ import annotations

import argparse
import json
import sys

from prinet.commands.options import above

HELP = "show what a dataset folder holds: sequences, frames per modality, rates, pairing yield, bad files"

EXAMPLES = """
  prinet inspect --data /data/mmaud                      # table of every sequence, then totals
  prinet inspect --data /data/mmaud/train/seq1 --gate-ms 30
  prinet inspect --data out/sim --json > inventory.json  # one JSON object
  prinet inspect --data /data/mmaud --skip-bad           # name and count bad files instead of stopping

JSON keys (--json):
  root, calib (path of calib.yaml or null), gate_ms, splits, expected_modalities,
  totals: {sequences, sequences_with_labels, frames: {modality: n}, span_s, n_reference, n_paired,
           n_usable, yield, empty_clouds: {modality: n}, bad_files (count)},
  sequences: [{split, name, key, path, frames: {modality: n}, t_start, t_end, span_s,
               rates: {modality: {rate_hz, median_gap_ms}}, empty_clouds: {modality: n},
               mean_points: {modality: points per frame after dropping zero rows},
               pairing: {reference, gate_ms, n_reference, n_paired, n_usable, yield,
                         dropped: {required modality: n}, matched: {modality: n},
                         median_abs_dt_ms: {modality: ms}} or null,
               has_labels, bbox_frames, missing_modalities: [sensor folders absent but not needed],
               bad_files: [{path, reason}]}],
  bad_files: [{path, reason}]   (all sequences)
Pairing: the nearest frame of every modality within the gate of each ground-truth time (each livox_avia
frame when labels are absent); a sample needs Image and livox_avia; n_usable excludes samples whose
paired file is unreadable."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset root, split folder or sequence folder")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.add_argument("--gate-ms", type=above(0.0), default=50.0, help="pairing gate in ms (default: 50)")
    parser.add_argument(
        "--skip-bad",
        action="store_true",
        help="name and count unreadable files and go on (default: stop at the first)",
    )
    parser.add_argument("--no-content", action="store_true", help="list file names only, do not open files")
    parser.add_argument(
        "--decode-images", action="store_true", help="decode every PNG (default: check headers)"
    )


def _fmt(v, spec: str = ".1f") -> str:
    return "-" if v is None else format(v, spec)


def _print_report(rep: dict, out) -> None:
    short = {
        "Image": "image",
        "livox_avia": "avia",
        "lidar_360": "mid360",
        "radar_enhance_pcl": "radar",
        "ground_truth": "gt",
        "class": "class",
        "bbox": "bbox",
    }
    mods = [m for m in short if m in rep["totals"]["frames"]]
    print(f"dataset {rep['root']}   calib: {rep['calib'] or 'none'}   gate: {rep['gate_ms']:g} ms", file=out)
    head = f"{'sequence':<20}" + "".join(f"{short[m]:>8}" for m in mods)
    head += (
        f"{'span s':>9}{'img Hz':>8}{'avia Hz':>8}{'gt Hz':>7}{'paired':>8}{'yield':>7}{'empty':>7}{'bad':>5}"
    )
    print(head, file=out)
    for s in rep["sequences"]:
        line = f"{s['key']:<20}" + "".join(f"{s['frames'].get(m, '-'):>8}" for m in mods)
        rates = {m: s["rates"].get(m, {}).get("rate_hz") for m in ("Image", "livox_avia", "ground_truth")}
        p = s["pairing"]
        line += f"{s['span_s']:>9.1f}{_fmt(rates['Image']):>8}{_fmt(rates['livox_avia']):>8}{_fmt(rates['ground_truth']):>7}"
        line += f"{(p['n_paired'] if p else '-'):>8}{(_fmt(p['yield'] * 100, '.0f') + '%') if p else '-':>7}"
        line += f"{sum(s['empty_clouds'].values()):>7}{len(s['bad_files']):>5}"
        print(line, file=out)
    t = rep["totals"]
    print(
        f"totals: {t['sequences']} sequences ({t['sequences_with_labels']} labelled), {t['span_s']:.1f} s, "
        f"{t['n_paired']}/{t['n_reference']} paired ({t['yield'] * 100:.1f}%), {t['n_usable']} usable, "
        f"empty clouds {t['empty_clouds']}, {t['bad_files']} bad files",
        file=out,
    )
    for s in rep["sequences"]:
        if s["missing_modalities"]:
            print(
                f"  missing: {s['key']}: {', '.join(s['missing_modalities'])} (not needed to preprocess)",
                file=out,
            )
    for b in rep["bad_files"]:
        print(f"  bad: {b['path']}: {b['reason']}", file=out)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from prinet.data.inventory import InventoryConfig, inventory
    from prinet.data.mmaud import open_dataset
    from prinet.data.pairing import PairingConfig

    cfg = InventoryConfig(
        pairing=PairingConfig(gate_ms=args.gate_ms),
        content=not args.no_content,
        decode_images=args.decode_images,
        skip_bad=args.skip_bad,
    )
    ds = open_dataset(args.data, skip_bad=args.skip_bad)
    bars = []

    def progress_factory(total: int):
        bar = tqdm(total=total, desc="checking files", unit="file", file=sys.stderr, leave=False)
        bars.append(bar)
        return bar.update

    try:
        rep = inventory(ds, cfg, progress_factory=progress_factory)
    finally:
        for bar in bars:
            bar.close()
    if args.json:
        print(json.dumps(rep, indent=1))
    else:
        _print_report(rep, sys.stdout)
    return 0
