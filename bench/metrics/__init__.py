"""The six rollout metrics of the paper, one module each (as the authors' code computes them),
plus divergence detection and aggregation over steps and trajectories."""
