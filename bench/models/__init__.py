"""Learned surrogate models (flax.linen)."""
