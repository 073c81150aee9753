# Reverse Poiseuille flow 2D (LagrangeBench 2D_RPF): periodic, the body force +-1 switching at y = 1
# A scene file (docs/scenes.md): `bench datasets generate` makes its dataset at each preset.
# Presets keep the physics and frame_dt; cells divide reference_length. Preset fields:
# cells, write_every (solver steps per frame), trajectories (TGV/DAM: seeds; RPF/LDC: one
# long run cut into splits), frames (stored, after skip_frames warm-up frames), relax_steps
# (of the initial lattice), rollout_steps (the evaluation horizon).
name: rpf2d
case: RPF
dim: 2
geometry:
  reference_length: 1.0
  tank: [1.0, 2.0]
  walls: []
  fluid: [1.0, 2.0]
flow:
  initial_velocity: zero
  viscosity: 0.1
  u_ref: 1.0
  u_max_factor: 1.25
  p_bg_factor: 0.05
  relax_p_bg_factor: 0.05
  force: {kind: rpf_step, magnitude: 1.0}
frame_dt: 0.05
presets:
  # paper: 41 001 frames, the first 998 skipped -> 40 003 stored (jaxsph.md §9.2)
  paper: {cells: 40, write_every: 100, trajectories: 1, frames: 40003, skip_frames: 998, relax_steps: 5000, rollout_steps: 400}
  cpu: {cells: 20, write_every: 50, trajectories: 1, frames: 1000, skip_frames: 400, relax_steps: 1000, rollout_steps: 100}
  # verdict: cpu's resolution at the paper's horizon, 4 test trajectories (docs/verdict.md)
  verdict: {cells: 20, write_every: 50, trajectories: 1, frames: 6496, skip_frames: 400, relax_steps: 1000, rollout_steps: 400}
  tiny: {cells: 10, write_every: 25, trajectories: 1, frames: 120, skip_frames: 20, relax_steps: 200, rollout_steps: 20}
