# Taylor-Green vortex 3D, Re 50 (LagrangeBench 3D_TGV): the periodic (2 pi)^3 box
# A scene file (docs/scenes.md): `bench datasets generate` makes its dataset at each preset.
# Presets keep the physics and frame_dt; cells divide reference_length. Preset fields:
# cells, write_every (solver steps per frame), trajectories (TGV/DAM: seeds; RPF/LDC: one
# long run cut into splits), frames (stored, after skip_frames warm-up frames), relax_steps
# (of the initial lattice), rollout_steps (the evaluation horizon).
name: tgv3d
case: TGV
dim: 3
geometry:
  reference_length: 6.283185307179586
  tank: [6.283185307179586, 6.283185307179586, 6.283185307179586]
  walls: []
  fluid: [6.283185307179586, 6.283185307179586, 6.283185307179586]
flow:
  initial_velocity: taylor_green
  viscosity: 0.02
  u_ref: 1.0
  p_bg_factor: 0.0
  relax_p_bg_factor: 0.01
frame_dt: 0.5
presets:
  paper: {cells: 20, write_every: 100, trajectories: 400, frames: 61, skip_frames: 0, relax_steps: 5000, rollout_steps: 55}
  cpu: {cells: 10, write_every: 50, trajectories: 4, frames: 61, skip_frames: 0, relax_steps: 500, rollout_steps: 55}
  # verdict: cpu's resolution at the paper's horizon, 4 test trajectories (docs/verdict.md)
  verdict: {cells: 10, write_every: 50, trajectories: 16, frames: 61, skip_frames: 0, relax_steps: 500, rollout_steps: 55}
  tiny: {cells: 6, write_every: 25, trajectories: 3, frames: 31, skip_frames: 0, relax_steps: 100, rollout_steps: 20}
