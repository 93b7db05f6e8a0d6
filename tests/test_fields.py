"""One cache field table: the writer, the reader, CacheDataset, Batch and example_batch all follow it."""

import dataclasses

import numpy as np
import pytest
import torch

from prinet.fields import BATCH_FIELDS, FIELD_NAMES, FIELDS, InputSizes, field_shapes
from prinet.models import Batch, example_batch
from prinet.preprocess.cache import Cache, input_sizes
from prinet.preprocess.dataset import CacheDataset
from prinet.preprocess.sample import Record
from prinet.profiles import PROFILES, model_profile
from prinet.storage import FormatError, read_json, write_json
from tests.fixtures.synthetic_cache import make_synthetic_cache

SIZES = InputSizes(crop_hw=(40, 48), depth_hw=(36, 44), geo_channels=4, max_points=17)  # all different


def test_table_names_are_unique_and_shapes_resolve():
    assert len(set(FIELD_NAMES)) == len(FIELDS)
    shapes = field_shapes(SIZES)
    assert shapes["left"] == ((3, 40, 48), "uint8") and shapes["geo"] == ((4, 36, 44), "float16")
    assert shapes["points"] == ((17, 3), "float32") and shapes["n_points"] == ((), "int32")
    assert InputSizes.from_shapes({k: s for k, (s, _) in shapes.items()}) == SIZES


def test_batch_and_record_carry_exactly_the_table():
    # and the three the training loop adds (cache indices, a frozen encoder's reused output, the class label)
    assert [f.name for f in dataclasses.fields(Batch)] == [f.name for f in BATCH_FIELDS] + [
        "index",
        "image_feature",
        "class_id",
    ]
    assert [f.name for f in dataclasses.fields(Record)] == [*FIELD_NAMES, "dropped_points"]


def test_example_batch_follows_the_table():
    cfg = model_profile("quick").at_sizes(SIZES)
    batch = example_batch(cfg, batch_size=3)
    shapes = field_shapes(SIZES)
    for f in BATCH_FIELDS:
        value = getattr(batch, f.name)
        assert tuple(value.shape) == (3, *shapes[f.name][0]), f.name
        assert value.is_floating_point() == (f.batch != "int"), f.name


FIXED = [f for f in BATCH_FIELDS if any(isinstance(d, int) for d in f.shape)]


@pytest.mark.parametrize("field", FIXED, ids=lambda f: f.name)
def test_batch_checks_every_fixed_dimension_of_the_table(field):
    fixed = [i for i, d in enumerate(field.shape) if isinstance(d, int)]
    shape = list(field_shapes(SIZES)[field.name][0])
    shape[fixed[0]] += 1
    value = torch.zeros(2, *shape, dtype=torch.int64 if field.batch == "int" else torch.float32)
    with pytest.raises(ValueError, match=f"Batch.{field.name}: expected shape"):
        Batch(**{field.name: value})


def test_writer_reader_and_dataset_follow_the_table(tmp_path):
    root = make_synthetic_cache(tmp_path / "c", n_sequences=2, per_sequence=3)
    cache = Cache(root)
    want = field_shapes(input_sizes(PROFILES["quick"].cache.sample))
    assert cache.fields == want  # manifest (writer) == table
    for name, (shape, dtype) in want.items():
        arr = np.load(root / "shards" / "train__seq0000__00000" / f"{name}.npy", mmap_mode="r")
        assert arr.shape == (3, *shape) and arr.dtype == np.dtype(dtype), name
    batch = CacheDataset(cache).__getitems__([0, 4])
    for f in BATCH_FIELDS:
        assert tuple(getattr(batch, f.name).shape) == (2, *want[f.name][0]), f.name


def test_a_cache_with_other_fields_is_refused(tmp_path):
    root = make_synthetic_cache(tmp_path / "c", n_sequences=2, per_sequence=2)
    manifest = read_json(root / "manifest.json")
    manifest["fields"]["speed"] = {"shape": [3], "dtype": "float32"}
    write_json(root / "manifest.json", manifest)
    with pytest.raises(
        FormatError, match=r"manifest.json: fields .*'speed'.* are not those of this prinet's field table"
    ):
        Cache(root)
