# Training configurations: one block per preset and model, then per-scene overrides.
# Every key is a field of bench.train.config.TrainConfig; an unknown key is an error.
# Inside a scene's model block, a block named after a variant (`g: {...}`) applies to it alone.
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
  cpu: &cpu_recipe
    # GNS-5-64 (LagrangeBench's small GNS) and SEGNN-3-32, trained for rollouts that hold the test
    # horizon rather than for minutes. The recipe for short budgets, chosen on the validation split
    # (benchmarks/learning_curve.py, ldc2d GNS, 3000 steps; figures in the README):
    # - learning rate 5e-4 after a linear warm-up over the first 2% of the steps, then decayed
    #   10x per half of the training (0.01x at the end): LagrangeBench's schedule (10x per 100k of
    #   500k steps) left a short training at 0.4x the start rate, still noisy at its end;
    # - pushforward unrolls 1/2/3 admitted from 10/30/50% of the steps (LagrangeBench: 4/60/80%),
    #   so the model trains on its own rollouts for half of a short budget;
    # - the kept checkpoint is the one with the most validation rollouts that hold the test
    #   horizon (select_rollout_steps -1: never diverged, and closer to the truth than standing
    #   still), the validation MSE deciding between equals;
    # - batch size 1 and LagrangeBench's noise (3e-4; 1e-3 for LDC/DAM 2D): kept.
    # The schedule below is for step_max; a scene's own step_max (and `bench train --steps`)
    # scales it: warm-up, decay, pushforward switches, validations, checkpoints.
    # Neighbour capacity 1.25 on every scene, not LagrangeBench's 2.0 for the walled ones: the
    # trainer grows the list on an overflow and redoes the step, so the multiplier only sets the
    # padding, and padded edges cost as much as real ones (benchmarks/train_capacity.py).
    # Validation on 2 chunks of 20 steps (plus their rollouts over the horizon for the selection).
    scale_schedule_with_steps: true
    gns: &cpu_gns
      capacity_multiplier: 1.25
      latent_size: 64
      num_mp_steps: 5
      lr_start: 5.0e-4
      lr_warmup_steps: 60
      lr_decay_steps: 1500
      step_max: 3000
      pushforward_steps: [-1, 300, 900, 1500]
      eval_every: 375
      eval_n_trajs: 2
      eval_rollout_steps: 20
      select_rollout_steps: -1
      checkpoint_every: 375
      log_every: 150
    segnn: &cpu_segnn
      capacity_multiplier: 1.25
      latent_size: 32
      num_mp_steps: 3
      lr_start: 5.0e-4
      lr_warmup_steps: 30
      lr_decay_steps: 750
      step_max: 1500
      pushforward_steps: [-1, 150, 450, 750]
      eval_every: 188
      eval_n_trajs: 2
      eval_rollout_steps: 20
      select_rollout_steps: -1
      checkpoint_every: 188
      log_every: 75
    # steps per scene: the 2D scenes first (their rollouts must hold 100-195 steps), dam2d at about
    # half the step rate of the other 2D scenes, the 3D ones as the remaining budget allows (a 3D
    # step costs 3-6x a 2D one). ldc3d GNS (benchmarks/learning_curve.py --test-probe, 1500
    # steps): the validation and test rollouts left the cavity at steps 8-44 at the validations
    # of steps 188-564 and 940, and held the 50-step horizon at 752, 1128 and 1316, both alike
    scenes:
      ldc2d:
        gns: {step_max: 4000}
        # SEGNN: the speeds |v| of the input velocities as scalar node features (LagrangeBench's
        # `magnitude_features`, off in its configs) and dam2d's wall distance (below). Without them
        # no validation of 2000 steps held the 100-step horizon (fluid crossed the right wall at the
        # lid's downstream corner by step 10); with them 2 of 7 did with seed 0, none of the first 6
        # with seeds 1 and 2 (README, known gaps)
        segnn: {step_max: 2000, magnitude_features: true, wall_distance: wall_layer, wall_distance_reach: 4.0}
      # dam2d: the bound feature from the stored wall layer, seen 4 radii ahead (README, the cpu
      # preset's known gaps): with LagrangeBench's (constant 1 inside the tank at this scale) the GNS
      # checkpoints that held the horizon were those whose front never reached the right wall
      dam2d:
        gns: {step_max: 2500, wall_distance: wall_layer, wall_distance_reach: 4.0}
        # SEGNN_g: twice the baseline's steps; over 1000 its validation rollouts' first wall
        # crossing moved from step 22 to 164 of the 195-step horizon, and none held
        segnn: {step_max: 1000, wall_distance: wall_layer, wall_distance_reach: 4.0, g: {step_max: 2000}}
      tgv3d: {gns: {step_max: 300}, segnn: {step_max: 150}}
      rpf3d: {gns: {step_max: 400}, segnn: {step_max: 100}}
      ldc3d: {gns: {step_max: 1500}, segnn: {step_max: 100}}
  # verdict: the cpu preset's resolution at the paper's horizons (bench/scenes.py), trained as cpu
  # is; the selection's validation rollouts hold the longer horizon and run from the second half of
  # the training on (select_rollouts_from): of the verdict chain's 12 TGV, LDC and RPF 2D
  # trainings, 11 kept a checkpoint from the second half, the twelfth a step-375 RPF model barely
  # closer to the truth than standing still, and the first half's rollouts were 5-31% of each
  # training's wall (benchmarks/selection_window.py)
  verdict:
    <<: *cpu_recipe
    gns: {<<: *cpu_gns, select_rollouts_from: 0.5}
    segnn: {<<: *cpu_segnn, select_rollouts_from: 0.5}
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
      select_rollout_steps: -1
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
      select_rollout_steps: -1
      checkpoint_every: 10
      log_every: 5
scenes:
  ldc2d: {noise_std: 1.0e-3}
  dam2d: {noise_std: 1.0e-3}
  rpf2d: {segnn: {lr_start: 1.0e-3}}
  rpf3d: {segnn: {lr_start: 1.0e-3}}
