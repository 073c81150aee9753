# Training configurations: one block per preset and model, then per-scene overrides.
# Every key is a field of bench.train.trainer.TrainConfig; an unknown key is an error.
# paper = the LagrangeBench configs exactly (lagrangebench.md §5): GNS-10-128 / SEGNN-10-64, lr 5e-4
# (SEGNN 1e-3 on RPF), noise 3e-4 (1e-3 for LDC2D and DAM2D), 500k steps, batch 1, pushforward
# steps [-1, 20000, 300000, 400000] / unrolls [0, 1, 2, 3] / probs [18, 2, 1, 1], eval every 10k
# steps on 50 validation rollouts of 20 steps.
presets:
  paper:
    gns:
      latent_size: 128
      num_mp_steps: 10
      lr_start: 5.0e-4
      step_max: 500000
      eval_every: 10000
      eval_n_trajs: 50
      eval_rollout_steps: 20
      checkpoint_every: 10000
      log_every: 1000
    segnn:
      latent_size: 64   # scalar units; hidden irreps 32x0e+32x1o
      num_mp_steps: 10
      lr_start: 5.0e-4
      step_max: 500000
      eval_every: 10000
      eval_n_trajs: 50
      eval_rollout_steps: 20
      checkpoint_every: 10000
      log_every: 1000
  cpu:
    # GNS-5-64 (LagrangeBench's small GNS) and SEGNN-3-32, sized for a 2-core CPU: all 20
    # trainings of `bench run all --preset cpu` (7 scenes x 2 models + _g for RPF 2D/3D and DAM 2D)
    # in about 40 minutes together. Steps per scene from measured rates
    # (benchmarks/cpu_training_sizes.py, steps/s: GNS tgv2d 22, rpf2d 13, ldc2d 9, dam2d 6,
    # tgv3d 3.7, rpf3d 2.3, ldc3d 2.2; SEGNN 12, 11, 8.6, 3.8, 2.8, 1.6, 1.5) for ~80 s of steps
    # each, plus compilation and validation. The schedule below is for step_max; a scene's own
    # step_max scales it (pushforward switches, validation, checkpoints, lr decay).
    # Neighbour capacity 1.25 on every scene, not LagrangeBench's 2.0 for the walled ones: the
    # trainer grows the list on an overflow and redoes the step, so the multiplier only sets the
    # padding, and padded edges cost as much as real ones (benchmarks/train_capacity.py: GNS-5-64
    # step on dam2d 1.55x, ldc3d 1.45x, SEGNN-3-32 on dam2d 1.52x faster; the sums are the same).
    scale_schedule_with_steps: true
    gns:
      capacity_multiplier: 1.25
      latent_size: 64
      num_mp_steps: 5
      lr_start: 5.0e-4
      lr_decay_steps: 5000
      step_max: 2000
      pushforward_steps: [-1, 500, 1200, 1600]
      eval_every: 500
      eval_n_trajs: 4
      eval_rollout_steps: 20
      checkpoint_every: 500
      log_every: 100
    segnn:
      capacity_multiplier: 1.25
      latent_size: 32
      num_mp_steps: 3
      lr_start: 5.0e-4
      lr_decay_steps: 2500
      step_max: 1000
      pushforward_steps: [-1, 300, 700, 900]
      eval_every: 250
      eval_n_trajs: 4
      eval_rollout_steps: 20
      checkpoint_every: 250
      log_every: 50
    scenes:
      rpf2d: {gns: {step_max: 1200}}
      ldc2d: {gns: {step_max: 1000}, segnn: {step_max: 800}}
      dam2d: {gns: {step_max: 600}, segnn: {step_max: 400}}
      tgv3d: {gns: {step_max: 400}, segnn: {step_max: 300}}
      rpf3d: {gns: {step_max: 250}, segnn: {step_max: 170}}
      ldc3d: {gns: {step_max: 250}, segnn: {step_max: 160}}
  tiny:
    gns:
      latent_size: 16
      num_mp_steps: 2
      lr_start: 1.0e-3
      lr_decay_steps: 1000
      step_max: 40
      pushforward_steps: [-1, 20]
      pushforward_unrolls: [0, 1]
      pushforward_probs: [4, 1]
      eval_every: 20
      eval_n_trajs: 2
      eval_rollout_steps: 10
      checkpoint_every: 20
      log_every: 10
    segnn:
      latent_size: 8
      num_mp_steps: 2
      lr_start: 1.0e-3
      lr_decay_steps: 1000
      step_max: 20
      pushforward_steps: [-1, 10]
      pushforward_unrolls: [0, 1]
      pushforward_probs: [4, 1]
      eval_every: 10
      eval_n_trajs: 2
      eval_rollout_steps: 10
      checkpoint_every: 10
      log_every: 5
scenes:
  ldc2d: {noise_std: 1.0e-3}
  dam2d: {noise_std: 1.0e-3}
  rpf2d: {segnn: {lr_start: 1.0e-3}}
  rpf3d: {segnn: {lr_start: 1.0e-3}}
