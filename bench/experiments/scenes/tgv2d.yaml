# Taylor-Green vortex 2D, Re 100 (LagrangeBench 2D_TGV): the periodic unit square
# A scene file (docs/scenes.md): `bench datasets generate` makes its dataset at each preset.
# Presets keep the physics and frame_dt; cells divide reference_length. Preset fields:
# cells, write_every (solver steps per frame), trajectories (TGV/DAM: seeds; RPF/LDC: one
# long run cut into splits), frames (stored, after skip_frames warm-up frames), relax_steps
# (of the initial lattice), rollout_steps (the evaluation horizon).
name: tgv2d
case: TGV
dim: 2
geometry:
  reference_length: 1.0
  tank: [1.0, 1.0]
  walls: []
  fluid: [1.0, 1.0]
flow:
  initial_velocity: taylor_green
  viscosity: 0.01
  u_ref: 1.0
  p_bg_factor: 0.0
  relax_p_bg_factor: 0.0
frame_dt: 0.04
presets:
  paper: {cells: 50, write_every: 100, trajectories: 200, frames: 126, skip_frames: 0, relax_steps: 5000, rollout_steps: 120}
  cpu: {cells: 25, write_every: 50, trajectories: 8, frames: 126, skip_frames: 0, relax_steps: 1000, rollout_steps: 120}
  # verdict: cpu's resolution at the paper's horizon, 4 test trajectories (docs/verdict.md)
  verdict: {cells: 25, write_every: 50, trajectories: 16, frames: 126, skip_frames: 0, relax_steps: 1000, rollout_steps: 120}
  tiny: {cells: 10, write_every: 20, trajectories: 4, frames: 51, skip_frames: 0, relax_steps: 200, rollout_steps: 20}
