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
    # GNS-5-64 (LagrangeBench's small GNS) and SEGNN-3-32, sized for a 2-core CPU: the 20 trainings
    # of `bench run all --preset cpu` (7 scenes x 2 models + _g for RPF 2D/3D and DAM 2D) in about
    # 25 minutes together (measured at 0.5.1: 24.1 min with 2 workers; the whole chain 71.9 min, of
    # which the datasets take 20.5). Steps per scene from measured
    # rates (benchmarks/cpu_training_sizes.py, float64 enabled as in every bench task; steps/s with
    # bench 0.4: GNS tgv2d 14, rpf2d 13, ldc2d 14, dam2d 7.6, tgv3d 6.0; SEGNN tgv2d 8.3, rpf2d 8.0,
    # ldc2d 8.7, dam2d 5.1) plus compilation (GNS ~13 s, SEGNN ~25-30 s) and validation.
    # The schedule below is for step_max; a scene's own step_max scales it (pushforward switches,
    # validation, checkpoints, lr decay).
    # Neighbour capacity 1.25 on every scene, not LagrangeBench's 2.0 for the walled ones: the
    # trainer grows the list on an overflow and redoes the step, so the multiplier only sets the
    # padding, and padded edges cost as much as real ones (benchmarks/train_capacity.py: GNS-5-64
    # step on dam2d 1.55x, ldc3d 1.45x, SEGNN-3-32 on dam2d 1.52x faster; the sums are the same).
    # Validation on 2 chunks of 20 steps: an early SEGNN clusters particles, and its validation
    # rollouts then cost more than its training steps (dam2d: 36 s for 4 chunks).
    scale_schedule_with_steps: true
    gns:
      capacity_multiplier: 1.25
      latent_size: 64
      num_mp_steps: 5
      lr_start: 5.0e-4
      lr_decay_steps: 3750
      step_max: 1500
      pushforward_steps: [-1, 375, 900, 1200]
      eval_every: 375
      eval_n_trajs: 2
      eval_rollout_steps: 20
      checkpoint_every: 375
      log_every: 75
    segnn:
      capacity_multiplier: 1.25
      latent_size: 32
      num_mp_steps: 3
      lr_start: 5.0e-4
      lr_decay_steps: 1500
      step_max: 600
      pushforward_steps: [-1, 180, 420, 540]
      eval_every: 150
      eval_n_trajs: 2
      eval_rollout_steps: 20
      checkpoint_every: 150
      log_every: 30
    scenes:
      rpf2d: {gns: {step_max: 900}}
      ldc2d: {gns: {step_max: 750}, segnn: {step_max: 480}}
      dam2d: {gns: {step_max: 450}, segnn: {step_max: 240}}
      tgv3d: {gns: {step_max: 300}, segnn: {step_max: 180}}
      rpf3d: {gns: {step_max: 190}, segnn: {step_max: 100}}
      ldc3d: {gns: {step_max: 190}, segnn: {step_max: 100}}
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
