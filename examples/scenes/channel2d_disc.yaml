# A periodic channel with a disc obstacle, driven by a constant body force: flow past a cylinder
# between two walls, a scene none of the reference suites has. A scene file (docs/scenes.md):
#   bench scenes examples/scenes/channel2d_disc.yaml
#   bench datasets generate examples/scenes/channel2d_disc.yaml --preset tiny
#   bench run all --preset tiny --scenes examples/scenes/channel2d_disc.yaml
# Without the disc the force would drive a Poiseuille flow of peak speed g H^2 / (8 nu) = 1.0; the
# disc (diameter 0.3 H) slows it and sheds a steady wake at Re = u D / nu ~ 6.
name: channel2d_disc
case: CHANNEL
dim: 2
geometry:
  reference_length: 1.0  # the channel height H
  tank: [2.0, 1.0]
  walls: [y]  # x is periodic
  fluid: [2.0, 1.0]  # the whole channel, less the disc
  obstacles:
    - disc: {center: [0.5, 0.5], radius: 0.15}
flow:
  initial_velocity: zero
  viscosity: 0.05
  u_ref: 1.0
  p_bg_factor: 0.05  # background pressure against the tensile instability in the wake
  relax_p_bg_factor: 0.05
  force: {kind: constant, direction: [1.0, 0.0], magnitude: 0.4}
frame_dt: 0.05
presets:
  # one long run cut into train/valid/test (as RPF and LDC), after a warm-up from rest
  tiny: {cells: 10, write_every: 25, trajectories: 1, frames: 120, skip_frames: 20, relax_steps: 200, rollout_steps: 20}
  cpu: {cells: 20, write_every: 50, trajectories: 1, frames: 1000, skip_frames: 400, relax_steps: 1000, rollout_steps: 100}
