"""A run's numbers depend on its own inputs, not on the runs a worker did before it.

Cell lists reuse the buffer sizes of their previous allocation (so that consumers compile once);
buffers of another length change the order of floating-point sums, so a training that followed
another one in the same process drifted (rpf2d GNS_g, 60 steps: loss 1.98592 alone, 1.98606 after
the baseline). `execute_task` makes every task size its lists from its own frames.
"""

import numpy as np
import pytest

from bench.case import graph as nb
from bench.case.checkpoint import load_checkpoint
from bench.data.metadata import load_metadata
from bench.harness.tasks import execute_task, make_task
from bench.train.config import TrainConfig

CONFIG = TrainConfig(
    latent_size=8,
    num_mp_steps=1,
    step_max=4,
    eval_every=0,
    log_every=0,
    checkpoint_every=0,
    input_seq_length=2,
    pushforward_steps=(-1,),
    pushforward_unrolls=(0,),
    pushforward_probs=(1,),
)


def _train(dataset, runs_dir) -> tuple[dict, dict]:
    task = make_task("train", {"train_config": CONFIG.to_dict()}, dataset=dataset)
    task["checkpoints"] = str(runs_dir / "ckpt")
    out = execute_task(task, str(runs_dir))
    assert out["status"] == "done", out["error"]
    return out["result"], load_checkpoint(out["result"]["checkpoint"]).extra


def _crowded(runs, scale: float) -> np.ndarray:
    """The first frame squeezed toward the box centre: as many particles, more pairs per particle."""
    r = runs[0][0]
    centre = r.mean(axis=0)
    return centre + scale * (r - centre)


def test_a_training_after_other_work_in_the_process_is_bit_identical_to_one_alone(make_dataset, tmp_path):
    folder, runs, _ = make_dataset("tgv2d", n_runs=4, n_frames=12)
    spec = nb.graph_spec(load_metadata(folder), CONFIG.capacity_multiplier)
    nb.graph_list_fns.cache_clear()  # a fresh process
    alone, alone_info = _train(folder, tmp_path / "alone")

    # earlier work of this process on the same particle count, with denser frames: a list whose
    # buffers hold the training's frames and are less than twice what they need, so an allocation
    # that remembered it would reuse its (larger) sizes
    fresh = nb.capacity(nb.graph_list_fns(spec).allocate(runs[0][0]))
    earlier = None
    for scale in (0.9, 0.85, 0.8, 0.75):
        cap = nb.capacity(nb.graph_list_fns(spec).allocate(_crowded(runs, scale)))
        if cap["pair"] > fresh["pair"] and cap["pair"] < 2 * fresh["pair"] and cap["cell"] < 2 * fresh["cell"]:
            earlier = cap
            break
    if earlier is None:
        pytest.fail(
            f"no squeezed frame gives a larger list below twice the fresh one ({fresh}): the test sets nothing up"
        )

    after, after_info = _train(folder, tmp_path / "after")
    assert after_info["neighbor_capacity"] == alone_info["neighbor_capacity"] != earlier
    assert after["final_train_loss"] == alone["final_train_loss"]


def test_forgetting_sizes_drops_the_lists_cached_relaxations_kept(make_dataset):
    import jax.numpy as jnp

    from bench.case.simulator import compiled_relaxation, forget_neighbour_buffer_sizes
    from bench.scenes import get_scene

    folder, runs, tags = make_dataset("ldc2d", n_runs=4, n_frames=12)  # walled: bench's cell list
    rlx, _ = compiled_relaxation(load_metadata(folder), get_scene("ldc2d"), tags, viscous=False)
    r = jnp.asarray(runs[0][0])
    own = rlx.first_list(r).idx.shape
    rlx.keep_list(rlx.allocate(r, extra_capacity=64))  # grown by an earlier rollout (another task)
    assert rlx.first_list(r).idx.shape != own
    forget_neighbour_buffer_sizes()
    assert rlx.first_list(r).idx.shape == own
