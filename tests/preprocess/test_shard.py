"""`prinet preprocess --shard I/N` + `--finalize`: two shares into one folder give the single run's cache, file
for file; a share never writes the manifest; missing, stale or mixed parts are named; bad --shard is usage."""

import dataclasses
import json
import shutil

import pytest
import yaml

from prinet.cli import main
from prinet.config import to_dict
from prinet.data.sim.simulator import load_scenario, simulate
from prinet.preprocess.build import build_cache
from prinet.preprocess.shares import assign_sequences, build_share, finalize_cache
from prinet.profiles import cache_profile
from tests.fixtures.cli import SCENARIO, Case, check_case

CONFIG = dataclasses.replace(cache_profile("quick"), shard_size=8)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """3 flights of 1.5 s, so that 2 shares are uneven and one holds two sequences."""
    root = tmp_path_factory.mktemp("shard_sim")
    (root / "tiny.yaml").write_text(SCENARIO)
    simulate(load_scenario(root / "tiny.yaml"), root / "data", sequences=3, seed=7)
    return root / "data"


@pytest.fixture(scope="module")
def single(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("single") / "cache"
    build_cache(data, out, CONFIG, workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def shared(data, tmp_path_factory):
    """The cache of shares 2/2 then 1/2, finalized; and a copy of the folder before the finalize step."""
    out = tmp_path_factory.mktemp("shared") / "cache"
    for share in ((2, 2), (1, 2)):
        build_share(data, out, CONFIG, share, workers=1, progress=False)
        assert not (out / "manifest.json").exists(), f"share {share} wrote the manifest"
    before = out.parent / "before"
    shutil.copytree(out, before)
    finalize_cache(data, out, CONFIG)
    return out, before


@pytest.fixture(scope="module")
def config_yaml(tmp_path_factory):
    path = tmp_path_factory.mktemp("shard_config") / "cache.yaml"
    path.write_text(yaml.safe_dump(to_dict(CONFIG)))
    return path


def files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_two_shares_and_finalize_equal_a_single_run_file_for_file(single, shared):
    out, _ = shared
    want, got = files(single), files(out)
    parts = {k for k in got if k.startswith("parts/")}
    assert parts == {"parts/part-1-of-2.json", "parts/part-2-of-2.json"}
    assert set(got) - parts == set(want)
    assert json.loads(got["manifest.json"]) == json.loads(want["manifest.json"])
    differing = [name for name in want if got[name] != want[name]]
    assert differing == []  # the manifest, every shard's .npy and meta.json, byte for byte
    assert len(json.loads(want["manifest.json"])["shards"]) > 3


def test_parts_are_disjoint_cover_every_sequence_and_balance_frames(single, shared):
    out, _ = shared
    manifest = json.loads((single / "manifest.json").read_text())
    p1, p2 = (json.loads((out / "parts" / f"part-{i}-of-2.json").read_text()) for i in (1, 2))
    assert not set(p1["sequences"]) & set(p2["sequences"])
    assert set(p1["sequences"]) | set(p2["sequences"]) == set(manifest["counts"]["pairing"])
    assert {len(p1["sequences"]), len(p2["sequences"])} == {1, 2}
    assert p1["samples"] + p2["samples"] == manifest["counts"]["samples"]
    names = [s["name"] for s in p1["shards"] + p2["shards"]]
    assert sorted(names) == sorted(s["name"] for s in manifest["shards"])


def test_assignment_is_balanced_deterministic_and_refuses_too_many_shares():
    frames = {"train/seq0001": 10, "train/seq0002": 40, "test/seq0003": 25, "val/seq0004": 20}
    # 40 -> 1, 25 -> 2, 20 -> 2 (25 < 40), 10 -> 1 (40 < 45): 50 and 45 frames
    assert assign_sequences(frames, 2) == [
        ["train/seq0001", "train/seq0002"],
        ["test/seq0003", "val/seq0004"],
    ]
    assert assign_sequences(frames, 1) == [list(frames)]
    assert assign_sequences(frames, 4) == [
        ["train/seq0002"],
        ["test/seq0003"],
        ["val/seq0004"],
        ["train/seq0001"],
    ]
    with pytest.raises(ValueError, match=r"the dataset has 4 sequence\(s\) .* use N <= 4"):
        assign_sequences(frames, 5)


def test_rerun_share_reuses_its_shards_and_keeps_the_other_shares_temporary_folders(data, shared, tmp_path):
    _, before = shared
    out = tmp_path / "cache"
    shutil.copytree(before, out)
    part = json.loads((out / "parts" / "part-1-of-2.json").read_text())
    other = json.loads((out / "parts" / "part-2-of-2.json").read_text())["shards"][0]["name"]
    mine = part["shards"][0]["name"]
    # a share writing beside this one, and a leftover of this share killed mid-shard
    (out / "shards" / f".tmp-{other}-99999").mkdir()
    (out / "shards" / f".tmp-{mine}-99999").mkdir()
    stamps = {p: p.stat().st_mtime_ns for p in (out / "shards").glob("*/left.npy")}
    assert build_share(data, out, CONFIG, (1, 2), workers=1, progress=False) == part
    assert {p: p.stat().st_mtime_ns for p in (out / "shards").glob("*/left.npy")} == stamps
    assert (out / "shards" / f".tmp-{other}-99999").is_dir()
    assert not (out / "shards" / f".tmp-{mine}-99999").exists()
    assert not (out / "manifest.json").exists()


def test_finalize_names_a_deleted_shard_and_the_share_to_rerun(data, shared, tmp_path):
    _, before = shared
    out = tmp_path / "cache"
    shutil.copytree(before, out)
    part = json.loads((out / "parts" / "part-2-of-2.json").read_text())
    shutil.rmtree(out / "shards" / part["shards"][-1]["name"])
    with pytest.raises(
        ValueError, match=rf"1 shard\(s\) missing .*{part['shards'][-1]['name']}.*rerun share\(s\) 2/2"
    ):
        finalize_cache(data, out, CONFIG)
    assert not (out / "manifest.json").exists()


def test_finalize_refuses_parts_of_another_config_or_assignment(data, shared, tmp_path):
    _, before = shared
    out = tmp_path / "cache"
    shutil.copytree(before, out)
    path = out / "parts" / "part-1-of-2.json"
    record = json.loads(path.read_text())
    path.write_text(json.dumps({**record, "sequences": record["sequences"][:-1] or ["train/seq9999"]}))
    with pytest.raises(ValueError, match=r"part-1-of-2\.json: holds sequences .*the dataset changed since"):
        finalize_cache(data, out, CONFIG)
    path.write_text(json.dumps({**record, "config_hash": "0123"}))
    with pytest.raises(ValueError, match=r"part-1-of-2\.json: made with config hash 0123"):
        finalize_cache(data, out, CONFIG)
    shutil.copy(path, out / "parts" / "part-1-of-3.json")
    with pytest.raises(ValueError, match=r"records of several share counts \(N = 2: .*; N = 3: part-1-of-3"):
        finalize_cache(data, out, CONFIG)
    assert not (out / "manifest.json").exists()


ARGS = ("preprocess", "--data", "{data}", "--out", "{tmp}/out", "--config", "{config}", "--no-progress")


def only_part(index):
    def prepare(tmp, ctx):
        shutil.copytree(ctx["before"], tmp / "out")
        (tmp / "out" / "parts" / f"part-{index}-of-2.json").unlink()

    return prepare


CASES = [
    *(
        Case(
            f"--shard {bad}",
            (*ARGS, f"--shard={bad}"),
            2,
            "argument --shard: expected I/N with 1 <= I <= N",
            ("out",),
        )
        for bad in ("0/2", "3/2", "x", "2", "1/0", "-1/2", "1/x", "1/2/3", "")
    ),
    Case("--shard with --finalize", (*ARGS, "--shard", "1/2", "--finalize"), 2, "not allowed with", ("out",)),
    Case(
        "finalize, no shares run",
        (*ARGS, "--finalize"),
        1,
        "out/parts: no share records (part-I-of-N.json); run `prinet preprocess --shard I/N`",
        ("out/manifest.json",),
    ),
    Case(
        "finalize, part 2 missing",
        (*ARGS, "--finalize"),
        1,
        "out/parts: missing part(s) 2/2 of 2 (found 1/2)",
        ("out/manifest.json",),
        only_part(2),
    ),
    Case(
        "finalize, part 1 missing",
        (*ARGS, "--finalize"),
        1,
        "out/parts: missing part(s) 1/2 of 2 (found 2/2)",
        ("out/manifest.json",),
        only_part(1),
    ),
]


@pytest.mark.parametrize("case", CASES, ids=str)
def test_hostile_shard(case, data, shared, config_yaml, tmp_path, capsys):
    check_case(case, tmp_path, capsys, data=data, before=shared[1], config=config_yaml)


def test_cli_share_and_finalize(data, single, config_yaml, tmp_path, capsys):
    argv = ["preprocess", "--data", str(data), "--out", str(tmp_path / "c"), "--config", str(config_yaml)]
    argv += ["--no-progress", "--workers", "1"]
    assert main([*argv, "--shard", "1/2"]) == 0
    line = json.loads(capsys.readouterr().out)
    assert line["share"] == "1/2" and line["samples"] > 0 and not (tmp_path / "c" / "manifest.json").exists()
    assert main([*argv, "--shard", "2/2"]) == 0
    assert main([*argv, "--finalize"]) == 0
    final = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert final["samples"] == json.loads((single / "manifest.json").read_text())["counts"]["samples"]
    assert (tmp_path / "c" / "manifest.json").read_bytes() == (single / "manifest.json").read_bytes()
