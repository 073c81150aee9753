import dataclasses
import filecmp

import numpy as np
import pytest

import bench.generate as generate
from bench.data import read_split
from bench.data.metadata import load_metadata
from bench.data.verify import verify_dataset
from bench.generate import GenerateOptions, generate_scene, work_folder
from bench.scenes import get_scene
from bench.sph.solver import SPHSolver


def small(name, n_trajectories, n_frames=12, skip=0):
    """A scene with a test preset smaller than `tiny`, so generation runs in seconds."""
    scene = get_scene(name)
    preset = dataclasses.replace(
        scene.preset("tiny"), n_trajectories=n_trajectories, n_frames=n_frames, skip_first_n_frames=skip, relax_steps=40
    )
    return dataclasses.replace(scene, presets={"tiny": preset})


def options(tmp_path, sub):
    return GenerateOptions(preset="tiny", out=tmp_path / sub, progress=False)


def same_files(a, b):
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    match, mismatch, errors = filecmp.cmpfiles(a, b, names, shallow=False)
    return mismatch == [] and errors == []


def test_generation_is_deterministic_and_valid(tmp_path):
    scene = small("tgv2d", n_trajectories=3)
    a = generate_scene(scene, options(tmp_path, "a"))
    b = generate_scene(scene, options(tmp_path, "b"))
    assert same_files(a, b), "same seed must give the same bytes"
    report = verify_dataset(a, check_statistics=True)
    assert report.ok, report.text()
    m = load_metadata(a)
    assert m["bench"]["seeds"] == [0, 1, 2] and m["num_trajs_train"] == 1
    assert m["bench"]["float64"] is True and m["bench"]["neighbor_skin"] == 0.5  # how it was made
    (train,) = read_split(a, "train")
    assert train.position.shape == (12, 100, 2)
    assert not work_folder(a).exists()
    c = generate_scene(scene, dataclasses.replace(options(tmp_path, "c"), seed=5))
    assert not np.array_equal(read_split(c, "train")[0].position, train.position)


def test_interrupted_generation_resumes_without_recomputing(tmp_path, monkeypatch):
    scene = small("ldc2d", n_trajectories=1, n_frames=14, skip=3)
    reference = generate_scene(scene, options(tmp_path, "ref"))

    monkeypatch.setattr(generate, "SEGMENT_FRAMES", 4)
    calls = {"n": 0}
    real_advance = SPHSolver.advance

    def interrupting(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 9 + 1:  # the relaxation's block, then 9 frames: mid-run, after two segments
            raise KeyboardInterrupt
        return real_advance(self, *args, **kwargs)

    monkeypatch.setattr(SPHSolver, "advance", interrupting)
    opts = options(tmp_path, "resumed")
    with pytest.raises(KeyboardInterrupt):
        generate_scene(scene, opts)
    folder = reference.parent.parent.parent / "resumed" / reference.relative_to(reference.parent.parent)
    assert not folder.exists(), "an interrupted generation must not leave a dataset folder"
    assert len(list(work_folder(folder).rglob("segment_*.npz"))) == 3  # frame 0, 4 and 8

    calls["n"] = -(10**9)  # no more interruptions; count the frames computed on resume
    resumed = generate_scene(scene, opts)
    frames_after_resume = calls["n"] + 10**9
    assert frames_after_resume == (3 + 14 - 1) - 8  # only frames 9..16; relaxation not redone
    assert same_files(reference, resumed), "resumed generation must give the same bytes"


def test_bad_scene_name_is_one_line_error(capsys):
    from bench.cli import main

    assert main(["datasets", "generate", "tgv9d", "--preset", "tiny"]) == 1
    err = capsys.readouterr().err
    assert "unknown scene 'tgv9d'" in err and "Traceback" not in err


def test_an_existing_dataset_made_otherwise_is_refused_not_returned(tmp_path):
    # `--seed 7` returned the seed-0 folder "(0.0 s)" with exit 0 before
    import json

    from bench.data.assemble import dataset_path

    scene = get_scene("tgv2d")
    made = GenerateOptions(preset="tiny", out=tmp_path, progress=False)
    folder = dataset_path(tmp_path, scene, "tiny")
    folder.mkdir(parents=True)
    seeds = generate.run_seeds(scene, made)
    (folder / "metadata.json").write_text(json.dumps({"bench": {"scene": "tgv2d", "seeds": seeds, "float64": True}}))
    assert generate_scene(scene, made) == folder  # asked as made: reused
    with pytest.raises(ValueError, match=r"made with seeds \[0, 1, 2, 3\] \(asked: \[7, 8, 9, 10\]\).*remove it"):
        generate_scene(scene, dataclasses.replace(made, seed=7))
    with pytest.raises(ValueError, match=r"float64 True \(asked: False\)"):
        generate_scene(scene, dataclasses.replace(made, float64=False))
    # the skin is recorded by datasets made since; an older one (no record) is taken as made with any
    assert generate_scene(scene, dataclasses.replace(made, neighbor_skin=1.0)) == folder
    meta = {"bench": {"scene": "tgv2d", "seeds": seeds, "float64": True, "neighbor_skin": 0.5}}
    (folder / "metadata.json").write_text(json.dumps(meta))
    assert generate_scene(scene, made) == folder
    with pytest.raises(ValueError, match=r"neighbor_skin 0.5 \(asked: 1.0\)"):
        generate_scene(scene, dataclasses.replace(made, neighbor_skin=1.0))


def test_a_presets_own_regularisation_is_recorded_and_a_dataset_made_without_it_refused(tmp_path):
    """A preset's `scheme:` (the verdict DAM's shifting and bulk summation) is what its dataset is
    made with; the metadata records it, and a folder made with the authors' scheme (nothing
    recorded) is not handed back for it."""
    import json

    scene = small("dam2d", 3, n_frames=4)
    scheme = (("bulk_summation", True), ("particle_shifting", 0.5))
    scene = dataclasses.replace(scene, presets={"tiny": dataclasses.replace(scene.preset("tiny"), scheme=scheme)})
    folder = generate_scene(scene, options(tmp_path, "regularised"))
    assert load_metadata(folder)["bench"]["solver_scheme"] == {"bulk_summation": True, "particle_shifting": 0.5}
    assert generate_scene(scene, options(tmp_path, "regularised")) == folder  # asked as made: reused

    meta = json.loads((folder / "metadata.json").read_text())
    del meta["bench"]["solver_scheme"]  # as the authors' scheme writes it
    (folder / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(
        ValueError, match=r"solver_scheme the authors' \(asked: \{'particle_shifting': 0.5, 'bulk_summation': True\}\)"
    ):
        generate_scene(scene, options(tmp_path, "regularised"))
    authors = small("dam2d", 3, n_frames=4)
    assert generate_scene(authors, options(tmp_path, "regularised")) == folder  # and it is the authors' one
