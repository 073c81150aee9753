# Dam break 2D (LagrangeBench 2D_DAM): a 2 x 1 water column in a 5.366 x 2 tank under gravity
# A scene file (docs/scenes.md): `bench datasets generate` makes its dataset at each preset.
# Presets keep the physics and frame_dt; cells divide reference_length. Preset fields:
# cells, write_every (solver steps per frame), trajectories (TGV/DAM: seeds; RPF/LDC: one
# long run cut into splits), frames (stored, after skip_frames warm-up frames), relax_steps
# (of the initial lattice), rollout_steps (the evaluation horizon).
name: dam2d
case: DAM
dim: 2
geometry:
  reference_length: 1.0  # the column height H
  tank: [5.366, 2.0]
  walls: [x, y]
  fluid: [2.0, 1.0]
flow:
  initial_velocity: zero
  viscosity: 5.0e-05
  u_ref: 1.4142135623730951  # sqrt(2 g H)
  u_max_factor: 1.4142135623730951  # sqrt(2)
  p_bg_factor: 0.0
  relax_p_bg_factor: 0.0
  density_evolution: true
  artificial_alpha: 0.1
  free_surface: true
  force: {kind: gravity, magnitude: 1.0}
frame_dt: 0.03
presets:
  # paper: 100 kept seeds (of 115; 15 blew up in LagrangeBench's generation)
  paper: {cells: 50, write_every: 100, trajectories: 100, frames: 401, skip_frames: 0, relax_steps: 5000, rollout_steps: 395}
  # 6 time units: collapse, impact on the far wall (t ~ 2.5), run-up and the plunging wave;
  # 8 seeds = 4 train, 2 valid, 2 test: with one validation run the checkpoint selection's
  # survival said little about the test's (benchmarks/learning_curve.py --test-probe)
  cpu: {cells: 25, write_every: 50, trajectories: 8, frames: 201, skip_frames: 0, relax_steps: 1000, rollout_steps: 195}
  # verdict: cpu's resolution at the paper's horizon, 4 test trajectories (docs/verdict.md). Over
  # 400 frames the authors' scheme leaves the weakly compressible band from frame 218 (fluid
  # paired, and sparser than its carried density); particle shifting with the bulk's summation
  # density keeps it in the band with the same dam-break front (docs/findings.md)
  verdict: {cells: 25, write_every: 50, trajectories: 16, frames: 401, skip_frames: 0, relax_steps: 1000, rollout_steps: 395,
            scheme: {particle_shifting: 0.5, bulk_summation: true}}
  tiny: {cells: 10, write_every: 20, trajectories: 4, frames: 61, skip_frames: 0, relax_steps: 200, rollout_steps: 20}
