"""Rough run-time estimates for `bench plan`, from per-particle throughputs of a small CPU
machine (benchmarks/sph_throughput.py, train_throughput.py and cpu_training_sizes.py measure them
on yours). Order-of-magnitude guides for planning, not promises: the measured times of finished
runs are in the run store.
"""

from __future__ import annotations

from bench.data.assemble import is_long_run
from bench.data.splits import frame_ranges, run_ranges
from bench.data.windows import eval_chunks
from bench.scenes import SCENES

SPH_PARTICLE_STEPS_PER_S = {2: 3e5, 3: 1e5}  # float64 ground truth
# seconds per training step per (particle x layer), at the reference width (GNS 128, SEGNN 64):
# train_throughput.py's GNS-10-128 and SEGNN-10-64 at 2500 particles. Other widths scale with the
# square root of the width ratio, not its square: at the cpu preset's widths the gathers and
# segment sums (linear in the width) and the per-step overheads outweigh the matrix products
TRAIN_S_PER_PARTICLE_LAYER = {"gns": (3.1e-5, 128), "segnn": (7.8e-5, 64)}
WIDTH_EXPONENT = 0.5
DIM_FACTOR = {2: 1.0, 3: 1.7}  # per particle-layer, a 3D step over a 2D one
RELAX_S_PER_PARTICLE_LOOP = {2: 2e-6, 3: 8e-6}
METRIC_S_PER_PARTICLE_FRAME = 2e-5


def n_particles(scene: str, preset: str) -> int:
    return int(SCENES[scene].dataset_particle_mask(preset).sum())


def generate_s(scene: str, preset: str) -> float:
    s = SCENES[scene]
    p = s.preset(preset)
    n = len(s.initial_lattice(preset)[0])
    steps = (p.skip_first_n_frames + p.n_frames) * p.write_every * p.n_trajectories + p.relax_steps * p.n_trajectories
    return steps * n / SPH_PARTICLE_STEPS_PER_S[s.dim]


def solver_timing_s(scene: str, preset: str, frames: int) -> float:
    """`frames` stored frames of the SPH solver (Table 4's ground-truth timing), compilation aside."""
    s = SCENES[scene]
    return frames * s.preset(preset).write_every * len(s.initial_lattice(preset)[0]) / SPH_PARTICLE_STEPS_PER_S[s.dim]


def train_step_s(scene: str, preset: str, model: str, latent: int, layers: int) -> float:
    # a researcher's model is estimated as a GNS of its width
    c, ref = TRAIN_S_PER_PARTICLE_LAYER.get(model, TRAIN_S_PER_PARTICLE_LAYER["gns"])
    return c * n_particles(scene, preset) * layers * (latent / ref) ** WIDTH_EXPONENT * DIM_FACTOR[SCENES[scene].dim]


def train_s(scene: str, preset: str, model: str, config: dict) -> float:
    """Training steps plus every validation: the rollouts of eval_rollout_steps and, where the
    checkpoint selection asks for them (select_rollout_steps, from select_rollouts_from on), the
    rollouts over the selection horizon on the same chunks, each step at about a third of a
    training step."""
    t = train_step_s(scene, preset, model, config["latent_size"], config["num_mp_steps"])
    evals = config["step_max"] // max(config["eval_every"], 1) if config["eval_every"] else 0
    n_eval = max(config["eval_n_trajs"], 1)
    horizon = config.get("select_rollout_steps", 0)
    if horizon < 0:
        horizon = SCENES[scene].preset(preset).n_rollout_steps
    # the validations whose step reaches select_rollouts_from x step_max (the loop's own test)
    start = config.get("select_rollouts_from", 0.0) * config["step_max"]
    selections = (
        sum(s >= start for s in range(config["eval_every"], config["step_max"] + 1, config["eval_every"]))
        if evals
        else 0
    )
    rollout_steps = n_eval * (evals * config["eval_rollout_steps"] + selections * horizon)
    return config["step_max"] * t + rollout_steps * t / 3 + 20.0


def eval_chunk_count(scene: str, preset: str, split: str, n_steps: int, input_seq_length: int = 6) -> int:
    """How many evaluation chunks of input_seq_length + n_steps frames the split holds at this
    preset (bench.data.windows.eval_chunks on the frame counts the generator writes)."""
    p = SCENES[scene].preset(preset)
    if is_long_run(SCENES[scene], preset):  # one run cut chronologically (RPF, LDC)
        a, b = frame_ranges(p.n_frames)[split]
        lengths = [b - a]
    else:
        a, b = run_ranges(p.n_trajectories)[split]
        lengths = [p.n_frames] * (b - a)
    try:
        return len(eval_chunks(lengths, input_seq_length, n_steps))
    except ValueError:  # too short for the horizon: the evaluation itself says so
        return 1


def evaluate_s(
    scene: str,
    preset: str,
    model: str,
    config: dict,
    loops: int,
    n_trajs: int,
    n_steps: int,
    stride: int,
    split: str = "test",
) -> float:
    """One evaluation: n_trajs chunks of the split (-1: every chunk it holds), n_steps each."""
    n = n_particles(scene, preset)
    t_model = train_step_s(scene, preset, model, config["latent_size"], config["num_mp_steps"]) / 3
    t_relax = loops * RELAX_S_PER_PARTICLE_LOOP[SCENES[scene].dim] * n
    held = eval_chunk_count(scene, preset, split, n_steps)
    trajs = held if n_trajs < 0 else min(n_trajs, held)
    return trajs * (n_steps * (t_model + t_relax) + n_steps / stride * n * METRIC_S_PER_PARTICLE_FRAME * 10) + 5.0
