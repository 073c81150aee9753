"""Fuzzing (issue 7) of the dataset reader and of the config loaders with hypothesis.

Every input either loads, and then holds only what the loader promises (finite numbers, known
tags, the right types), or raises the loader's one error type (DatasetError, ValueError) with a
one-line message naming the file or the key; never another exception, never a silent NaN.
Example counts are explicit per test (`--hypothesis-show-statistics` prints what ran).
"""

import copy
import dataclasses
import json
import math
import shutil
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from bench.data.errors import DatasetError
from bench.data.h5format import PARTICLE_TYPES, read_split
from bench.data.metadata import REQUIRED_KEYS, box_size, load_metadata, periodic_axes
from bench.geometry.box import DxGeometry
from bench.harness.spec import KEYS as SPEC_KEYS
from bench.harness.spec import load_benchmark_spec
from bench.relax import RelaxationConfigError, RelaxParams
from bench.train.config import TrainConfig
from bench.train.recipes import load_training_spec as load_train_spec
from bench.train.recipes import train_config

FUZZ = settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def fuzz(n: int) -> settings:
    """n examples, no deadline (a first HDF5 open or YAML parse can be slow on a busy machine)."""
    return settings(FUZZ, max_examples=n)


# JSON / YAML values: scalars of every kind (NaN, inf, huge integers, text), nested a little
SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats()
    | st.text(max_size=6)
    | st.sampled_from([0, 1, 2, 3, -1, 0.5, 1e308, -0.0])
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=10,
)
NUMBER_LISTS = st.lists(st.floats() | st.integers(-5, 5), max_size=4) | st.lists(
    st.lists(st.floats(), max_size=3), max_size=4
)
DELETE = object()


def one_line(e: Exception, *names) -> str:
    msg = str(e)
    assert msg and "\n" not in msg, repr(msg)
    assert any(str(n) in msg or repr(n) in msg for n in names), (names, msg)  # odd names are quoted
    return msg


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A valid tiny tgv2d dataset: its metadata and its train.h5 bytes."""
    from conftest import synthetic_runs

    from bench.data.assemble import assemble_dataset

    scene, runs, tags = synthetic_runs("tgv2d", 3, 20)
    folder = assemble_dataset(scene, "tiny", runs, tags, tmp_path_factory.mktemp("fuzz") / "ds")
    return {"metadata": json.loads((folder / "metadata.json").read_text()), "train": (folder / "train.h5").read_bytes()}


@pytest.fixture
def scratch():
    """A fresh folder per example (hypothesis runs many examples in one test call)."""

    def make() -> Path:
        return Path(tempfile.mkdtemp(dir=root))

    root = tempfile.mkdtemp(prefix="bench-fuzz-")
    yield make
    shutil.rmtree(root, ignore_errors=True)


# ---- the dataset reader: metadata.json -------------------------------------------------------------
def check_metadata(folder: Path) -> None:
    try:
        m = load_metadata(folder)
    except DatasetError as e:
        one_line(e, folder)
        return
    # what load_metadata promises, checked through its consumers
    dim = m["dim"]
    assert dim in (2, 3)
    box = box_size(m)
    assert box.shape == (dim,) and np.all(np.isfinite(box)) and np.all(box > 0)
    assert len(periodic_axes(m)) >= dim and all(isinstance(p, bool) for p in periodic_axes(m))
    g = DxGeometry.from_metadata(m)
    assert all(math.isfinite(v) and v > 0 for v in (g.dx, g.frame_time, *g.box))
    for k in ("vel_mean", "vel_std", "acc_mean", "acc_std"):
        assert np.all(np.isfinite(np.asarray(m[k], dtype=float))), k


@fuzz(300)
@given(
    edits=st.lists(
        st.tuples(
            st.sampled_from([*REQUIRED_KEYS, "case", "bench", "sequence_length_train"]) | st.text(max_size=4),
            st.just(DELETE) | VALUES | NUMBER_LISTS,
        ),
        max_size=4,
    )
)
def test_metadata_with_random_keys_types_and_values(base, scratch, edits):
    meta = copy.deepcopy(base["metadata"])
    for key, value in edits:
        if value is DELETE:
            meta.pop(key, None)
        else:
            meta[key] = value
    folder = scratch()
    (folder / "metadata.json").write_text(json.dumps(meta))  # NaN/Infinity are written as Python does
    check_metadata(folder)


@fuzz(200)
@given(
    cut=st.floats(0, 1), noise=st.binary(max_size=64), mode=st.sampled_from(["truncate", "append", "replace", "bytes"])
)
def test_metadata_file_with_damaged_bytes(base, scratch, cut, noise, mode):
    text = json.dumps(base["metadata"]).encode()
    i = int(cut * len(text))
    data = {
        "truncate": text[:i],
        "append": text + noise,
        "replace": text[:i] + noise + text[i + len(noise) :],
        "bytes": noise,
    }[mode]
    folder = scratch()
    (folder / "metadata.json").write_bytes(data)
    check_metadata(folder)


# ---- the dataset reader: HDF5 split files ------------------------------------------------------------
def check_split(folder: Path) -> None:
    try:
        trajs = read_split(folder, "train")
    except DatasetError as e:
        one_line(e, folder)
        return
    for t in trajs:
        assert np.issubdtype(t.position.dtype, np.floating) and t.position.ndim == 3
        assert t.particle_type.shape == (t.position.shape[1],)
        assert set(np.unique(t.particle_type).tolist()) <= set(PARTICLE_TYPES)
        assert np.all(np.isfinite(t.position[:, t.particle_type != -1])), "a silent NaN"


@fuzz(300)
@given(
    cut=st.floats(0, 1),
    flips=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), max_size=6),
    mode=st.sampled_from(["truncate", "flip", "both"]),
)
def test_split_file_truncated_or_with_flipped_bytes(base, scratch, cut, flips, mode):
    data = bytearray(base["train"])
    if mode in ("flip", "both"):
        for where, xor in flips:
            data[min(int(where * len(data)), len(data) - 1)] ^= xor
    if mode in ("truncate", "both"):
        data = data[: int(cut * len(data))]
    folder = scratch()
    (folder / "train.h5").write_bytes(bytes(data))
    check_split(folder)


DTYPES = st.sampled_from([np.float32, np.float64, np.float16, np.int32, np.uint8, np.bool_, np.int64])
SHAPES = hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=4)
ARRAYS = st.tuples(DTYPES, SHAPES).flatmap(lambda ds: hnp.arrays(ds[0], ds[1]))
TRAJ = st.fixed_dictionaries(
    {},
    optional={"position": ARRAYS | st.text(max_size=3), "particle_type": ARRAYS | st.integers(-3, 6), "extra": ARRAYS},
)


@st.composite
def consistent_trajectory(draw):
    """A well-formed group with random values: NaN/inf positions, unknown tags, padding."""
    t, n, dim = draw(st.integers(0, 4)), draw(st.integers(0, 5)), draw(st.integers(1, 3))
    pos = draw(hnp.arrays(draw(st.sampled_from([np.float32, np.float64])), (t, n, dim)))
    ptype = draw(hnp.arrays(np.int32, (n,), elements=st.integers(-2, 4)))
    return {"position": pos, "particle_type": ptype}


@fuzz(200)
@given(groups=st.lists(TRAJ | consistent_trajectory(), max_size=3), top_level_dataset=st.booleans())
def test_split_file_with_random_structure(scratch, groups, top_level_dataset):
    folder = scratch()
    with h5py.File(folder / "train.h5", "w") as f:
        for i, g in enumerate(groups):
            grp = f.create_group(f"{i:05d}")
            for name, value in g.items():
                grp.create_dataset(name, data=value)
        if top_level_dataset:
            f.create_dataset("99999", data=np.zeros(3))
    check_split(folder)


# ---- the config loaders ----------------------------------------------------------------------------------
GOOD_BLOCK = {"alpha_grid": [0.01, 0.03], "loops_grid": [3], "beta_grid": [0.2]}


def check_spec(path: Path, block) -> None:
    try:
        spec = load_benchmark_spec("tiny", path)
    except ValueError as e:
        one_line(e, path, *((k for k in block if isinstance(k, str)) if isinstance(block, dict) else ()))
        return
    assert spec.alpha_grid and all(isinstance(a, float) and math.isfinite(a) and a > 0 for a in spec.alpha_grid)
    assert all(isinstance(n, int) and n >= 1 for n in spec.loops_grid)
    assert all(isinstance(b, float) and math.isfinite(b) and b > 0 for b in spec.beta_grid)
    assert all(isinstance(n, int) and n >= 0 for n in spec.timing_loops)
    assert math.isfinite(spec.viscous_min_gain) and spec.metric_stride >= 1
    assert set(spec.tune_models) <= set(spec.models) and spec.scenes


@fuzz(300)
@given(
    edits=st.lists(
        st.tuples(
            st.sampled_from(sorted(SPEC_KEYS)) | st.text(max_size=4),
            st.just(DELETE)
            | VALUES
            | NUMBER_LISTS
            | st.lists(st.sampled_from(["gns", "segnn", "tgv2d", "x"]), max_size=3),
        ),
        max_size=4,
    )
)
def test_experiment_spec_with_random_keys_and_values(scratch, edits):
    block = dict(GOOD_BLOCK)
    for key, value in edits:
        if value is DELETE:
            block.pop(key, None)
        else:
            block[key] = value
    path = scratch() / "spec.yaml"
    path.write_text(yaml.safe_dump({"presets": {"tiny": block}}))
    check_spec(path, block)


@fuzz(200)
@given(
    doc=VALUES
    | st.text(max_size=40)
    | st.dictionaries(st.sampled_from(["presets", "x"]), VALUES | st.dictionaries(st.just("tiny"), VALUES))
)
def test_experiment_spec_with_a_random_document(scratch, doc):
    path = scratch() / "spec.yaml"
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    check_spec(path, {})


ANY = SCALARS | st.lists(st.integers(-3, 3), max_size=2)


@fuzz(500)
@given(loops=ANY | st.integers(-3, 12), alpha=ANY | st.floats(-1, 1), beta=ANY | st.floats(-1, 1))
def test_relaxation_parameters(loops, alpha, beta):
    try:
        p = RelaxParams(loops=loops, alpha=alpha, beta=beta)
    except RelaxationConfigError as e:
        one_line(e, "loops", "alpha", "beta")
        return
    assert isinstance(p.loops, int) and not isinstance(p.loops, bool) and p.loops >= 0
    for v in (p.alpha, p.beta):
        assert not isinstance(v, bool) and math.isfinite(v) and v >= 0
    if p.loops == 0:
        assert p.alpha == 0 and p.beta == 0 and not p.enabled
    else:
        assert p.alpha > 0 and p.enabled
    assert p.label() == "none" or p.label().startswith(f"l{p.loops}_a")


# train_config's own arguments (preset, model, scene, spec) are not overrides
FIELDS = sorted(f.name for f in dataclasses.fields(TrainConfig) if f.name != "model")
TRAIN_SPEC = load_train_spec()
NAMES = st.sampled_from(FIELDS) | st.text(min_size=1, max_size=5).filter(
    lambda k: k not in ("preset", "model", "scene", "spec")
)


@fuzz(300)
@given(overrides=st.dictionaries(NAMES, ANY | st.floats(), max_size=3))
@example(overrides={"variant": []})  # unhashable: once a TypeError from the variant-block lookup
def test_training_config_overrides(overrides):
    try:
        config = train_config("tiny", "gns", "tgv2d", TRAIN_SPEC, **overrides)
    except ValueError as e:
        one_line(e, *overrides)
        return
    for k, v in overrides.items():
        got = getattr(config, k)
        assert got == (tuple(v) if isinstance(v, list) else v), (k, v, got)
