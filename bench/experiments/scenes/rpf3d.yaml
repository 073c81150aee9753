# Reverse Poiseuille flow 3D (LagrangeBench 3D_RPF)
# A scene file (docs/scenes.md): `bench datasets generate` makes its dataset at each preset.
# Presets keep the physics and frame_dt; cells divide reference_length. Preset fields:
# cells, write_every (solver steps per frame), trajectories (TGV/DAM: seeds; RPF/LDC: one
# long run cut into splits), frames (stored, after skip_frames warm-up frames), relax_steps
# (of the initial lattice), rollout_steps (the evaluation horizon).
name: rpf3d
case: RPF
dim: 3
geometry:
  reference_length: 1.0
  tank: [1.0, 2.0, 0.5]
  walls: []
  fluid: [1.0, 2.0, 0.5]
flow:
  initial_velocity: zero
  viscosity: 0.1
  u_ref: 1.0
  u_max_factor: 1.25
  p_bg_factor: 0.02
  relax_p_bg_factor: 0.05
  force: {kind: rpf_step, magnitude: 1.0}
frame_dt: 0.1
presets:
  paper: {cells: 20, write_every: 100, trajectories: 1, frames: 20003, skip_frames: 498, relax_steps: 5000, rollout_steps: 400}
  # z = 0.5 must hold two kernel supports (6 dx) for the minimum image: at least 12 cells
  cpu: {cells: 12, write_every: 60, trajectories: 1, frames: 240, skip_frames: 50, relax_steps: 500, rollout_steps: 50}
  # verdict: cpu's resolution at the paper's horizon, 4 test trajectories (docs/verdict.md)
  verdict: {cells: 12, write_every: 60, trajectories: 1, frames: 6496, skip_frames: 50, relax_steps: 500, rollout_steps: 400}
  tiny: {cells: 12, write_every: 60, trajectories: 1, frames: 40, skip_frames: 5, relax_steps: 100, rollout_steps: 4}
