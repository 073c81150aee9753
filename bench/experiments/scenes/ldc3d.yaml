# Lid-driven cavity 3D, Re 100 (LagrangeBench 3D_LDC): walls on x and y, periodic z
# A scene file (docs/scenes.md): `bench datasets generate` makes its dataset at each preset.
# Presets keep the physics and frame_dt; cells divide reference_length. Preset fields:
# cells, write_every (solver steps per frame), trajectories (TGV/DAM: seeds; RPF/LDC: one
# long run cut into splits), frames (stored, after skip_frames warm-up frames), relax_steps
# (of the initial lattice), rollout_steps (the evaluation horizon).
name: ldc3d
case: LDC
dim: 3
geometry:
  reference_length: 1.0
  tank: [1.0, 1.0, 0.5]
  walls: [x, y]
  fluid: [1.0, 1.0, 0.5]
  lid_velocity: [1.0, 0.0, 0.0]
flow:
  initial_velocity: zero
  viscosity: 0.01
  u_ref: 1.0
  p_bg_factor: 0.01
  relax_p_bg_factor: 0.0
frame_dt: 0.09
presets:
  paper: {cells: 24, write_every: 100, trajectories: 1, frames: 20001, skip_frames: 555, relax_steps: 5000, rollout_steps: 400}
  cpu: {cells: 12, write_every: 50, trajectories: 1, frames: 240, skip_frames: 200, relax_steps: 500, rollout_steps: 50}
  # verdict: cpu's resolution at the paper's horizon, 4 test trajectories (docs/verdict.md)
  verdict: {cells: 12, write_every: 50, trajectories: 1, frames: 6496, skip_frames: 200, relax_steps: 500, rollout_steps: 400}
  tiny: {cells: 12, write_every: 50, trajectories: 1, frames: 40, skip_frames: 5, relax_steps: 100, rollout_steps: 4}
