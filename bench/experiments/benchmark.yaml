# The benchmark grid of `bench run all` / `bench plan`, one block per preset.
# Which runs exist follows from what each scene needs (bench/harness/spec.py):
# - every scene: the baseline model, with and without the tuned relaxation (GNS, GNS_p);
# - scenes with an external force (RPF 2D/3D, DAM 2D): the _g model as well (GNS_g, GNS_g,p);
#   RPF 2D has no GNS_p row in the paper's Table 1, we keep the paper's rows;
# - the viscous step (_nu) is tried on every tuning chain and kept only where it improves the
#   selection score by more than `viscous_min_gain` (the paper kept it for RPF 2D only);
# - wall treatment in the relaxation only for scenes with walls (automatic).
# Tuning (paper §3): on the validation split, (1) alpha with loops = 1, beta = 0; (2) loops at the
# best alpha; (3) beta at the best alpha and loops. Selection score: the mean of log10 of MSE,
# Sinkhorn and MSE_Ekin (the paper's three headline metrics; a scale-free geometric mean), a
# diverged configuration is never selected. tune_models: the models tuned; the others reuse the
# first model's values (the paper tuned on GNS-10-128 and reused them for SEGNN).
# alpha_margin m: a configuration (loops, alpha) is chosen only if the same loops at m x alpha
# also keep every validation rollout alive (the probes run beside each step; bench/harness/tuning.py).
# The paper's recipe has none (paper: 1); on the few validation rollouts of a short training a
# choice at the edge of the stable range falls over on the test split (cpu, tiny: 2).
# metric_guard g: no configuration is chosen whose validation MSE, Sinkhorn or MSE_Ekin is above
# g x the unrelaxed model's (the score, a mean of logs, would otherwise buy less Sinkhorn with more
# E_kin error); where every surviving one breaks it, the least excess is kept and Table 3 says so.
# The paper's recipe has none (null).
# seeds n: every (scene, model, variant) is trained with seeds 0..n-1 and every table row is
# evaluated on each (tuning on seed 0 alone, as the paper tuned once); the tables show the mean
# over seeds +- their standard deviation, and paper_vs_ours judges the per-seed ratios. Each seed
# costs a training and a test evaluation per row: 3 seeds triple the train and evaluate stages.
# relax_without_momentum: scenes whose relaxation moves the whole input window with its
# displacement, so the displacement corrects positions and does not become velocity (the authors'
# code carries it into the next step's velocity). No preset lists a scene: on the cpu DAM dataset
# it keeps the ground truth (the oracle model) in the tank at the paper's 3 loops / alpha 0.03,
# where the authors' scheme pushes it through the wall at step 91 of 195, but a trained GNS_g
# relaxed that way leaves the tank sooner (validation step 108 against 179 with momentum), because
# the carried displacement also turns the model's velocities away from the walls (docs/verdict.md).
# relax_complete_walls: walled scenes whose relaxation runs against the tank's three wall layers,
# rebuilt from the one the dataset stores (bench/geometry/wall_layers.py); the authors' code relaxes
# against the stored layer alone. On the verdict LDC 2D dataset the ground truth (the oracle model)
# relaxed at the paper's 5 loops / alpha 0.03 leaves the cavity at step 23 against one layer and
# holds 400 steps against three; a trained GNS relaxed so holds 400 where the stored layer loses it
# at step 71. On the verdict DAM 2D dataset the truth relaxed at the paper's 3 / 0.03 leaves at step
# 96 against three layers (82 against one), and the seed-0 GNS's validation rollouts at 183 (171);
# the verdict preset relaxes both walled scenes so (docs/verdict.md).
# pretrained: a folder of LagrangeBench 0.2.0 checkpoints (e.g. its published GNS-10-128 and
# SEGNN-10-64 with the paper datasets, downloaded outside bench), imported instead of trained for
# the (scene, model) pairs found there (`--pretrained DIR` on the command line does the same).
presets:
  paper:
    models: [gns, segnn]
    tune_models: [gns]
    alpha_grid: [0.001, 0.002, 0.005, 0.01, 0.02, 0.03, 0.05]
    loops_grid: [3, 5, 7, 10]
    beta_grid: [0.1, 0.2, 0.5, 1.0]
    viscous_min_gain: 0.01
    alpha_margin: 1.0
    metric_guard: null
    valid_trajs: -1
    test_trajs: -1
    metric_stride: 10
    timing_loops: [0, 1, 3, 5]
    pretrained: null  # the paper's protocol without training: a folder of LagrangeBench checkpoints
  cpu:
    models: [gns, segnn]
    tune_models: [gns]
    alpha_grid: [0.005, 0.01, 0.02, 0.03]
    loops_grid: [3, 5]
    beta_grid: [0.2, 1.0]
    viscous_min_gain: 0.01
    alpha_margin: 2.0
    metric_guard: 1.5
    valid_trajs: 2
    test_trajs: -1  # every test chunk (2 or fewer per cpu dataset)
    metric_stride: 10
    timing_loops: [0, 1, 3, 5]
    # two processes on this 2-core machine: 1.48x the throughput of one for rollouts (two dam2d
    # validation rollouts side by side 64 s, one alone 48 s), 1.27x for the SPH solver; Table 4's
    # timing runs still run alone, in the main process
    workers: 2
  # the scale of the verdict on the paper (docs/verdict.md): the cpu grids at the paper's horizons,
  # 4 test trajectories per scene, 3 training seeds of the judged model; the 2D scenes (a 3D one at
  # 400 steps needs a dataset of 6496 frames: `--scenes` adds it where the budget allows); GNS
  # alone, as the paper tuned on GNS and judges SEGNN on the same settings
  verdict:
    scenes: [tgv2d, rpf2d, ldc2d, dam2d]
    models: [gns]
    tune_models: [gns]
    seeds: 3
    alpha_grid: [0.005, 0.01, 0.02, 0.03]
    loops_grid: [3, 5]
    beta_grid: [0.2, 1.0]
    viscous_min_gain: 0.01
    alpha_margin: 2.0
    metric_guard: 1.5
    valid_trajs: 2
    test_trajs: -1
    metric_stride: 10
    timing_loops: [0, 1, 3, 5]
    workers: 2
    relax_complete_walls: [ldc2d, dam2d]
  tiny:
    models: [gns]
    tune_models: [gns]
    alpha_grid: [0.01, 0.03]
    loops_grid: [3]
    beta_grid: [0.2]
    viscous_min_gain: 0.01
    alpha_margin: 2.0
    metric_guard: 1.5
    valid_trajs: 1
    test_trajs: 2
    metric_stride: 2
    timing_loops: [0, 1, 3]
