"""Learned-simulator training: LagrangeBench-style preprocessing (features, noise, targets, integration)."""
