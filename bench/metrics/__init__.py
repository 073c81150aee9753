"""The six rollout metrics of the paper, one module each (../shared/reference/neuralsph.md §5),
plus divergence detection and aggregation over steps and trajectories."""
