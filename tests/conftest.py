import numpy as np
import pytest

from bench.data.assemble import assemble_dataset
from bench.scenes import get_scene


def synthetic_runs(scene_name: str, n_runs: int, n_frames: int, seed: int = 0, step: float = 0.01):
    """Random-walk trajectories on a tiny scene's dataset lattice; walls stay put, fluid wraps periodically."""
    scene = get_scene(scene_name)
    positions, tags = scene.initial_lattice("tiny")
    mask = scene.dataset_particle_mask("tiny")
    positions, tags = positions[mask], tags[mask]
    box = np.asarray(scene.box("tiny"))
    dx = scene.dx("tiny")
    rng = np.random.default_rng(seed)
    runs = []
    for _ in range(n_runs):
        steps = rng.normal(0.0, step * dx, size=(n_frames, *positions.shape))
        steps[:, tags != 0] = 0.0
        traj = positions[None] + np.cumsum(steps, axis=0)
        periodic = np.asarray(scene.periodic)
        traj = np.where(periodic, np.mod(traj, box), traj)
        runs.append(traj)
    return scene, runs, tags


@pytest.fixture
def make_dataset(tmp_path):
    def make(scene_name="tgv2d", n_runs=4, n_frames=30, name=None):
        scene, runs, tags = synthetic_runs(scene_name, n_runs, n_frames)
        folder = tmp_path / (name or f"{scene_name}_ds")
        assemble_dataset(scene, "tiny", runs, tags, folder)
        return folder, runs, tags

    return make
