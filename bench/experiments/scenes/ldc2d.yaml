# Lid-driven cavity 2D, Re 100 (LagrangeBench 2D_LDC): the top wall row moves at the lid velocity
# A scene file (docs/scenes.md): `bench datasets generate` makes its dataset at each preset.
# Presets keep the physics and frame_dt; cells divide reference_length. Preset fields:
# cells, write_every (solver steps per frame), trajectories (TGV/DAM: seeds; RPF/LDC: one
# long run cut into splits), frames (stored, after skip_frames warm-up frames), relax_steps
# (of the initial lattice), rollout_steps (the evaluation horizon).
name: ldc2d
case: LDC
dim: 2
geometry:
  reference_length: 1.0
  tank: [1.0, 1.0]
  walls: [x, y]
  fluid: [1.0, 1.0]
  lid_velocity: [1.0, 0.0]
flow:
  initial_velocity: zero
  viscosity: 0.01
  u_ref: 1.0
  p_bg_factor: 0.01
  relax_p_bg_factor: 0.0
frame_dt: 0.04
presets:
  paper: {cells: 50, write_every: 100, trajectories: 1, frames: 20003, skip_frames: 1248, relax_steps: 5000, rollout_steps: 400}
  cpu: {cells: 25, write_every: 50, trajectories: 1, frames: 1000, skip_frames: 750, relax_steps: 1000, rollout_steps: 100}
  # verdict: cpu's resolution at the paper's horizon, 4 test trajectories (docs/verdict.md)
  verdict: {cells: 25, write_every: 50, trajectories: 1, frames: 6496, skip_frames: 750, relax_steps: 1000, rollout_steps: 400}
  tiny: {cells: 10, write_every: 20, trajectories: 1, frames: 120, skip_frames: 50, relax_steps: 200, rollout_steps: 20}
