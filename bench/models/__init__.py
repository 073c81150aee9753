"""Learned surrogate models (flax.linen)."""

# The version of what a model learns from the same data and recipe (its layers, its
# initialisation), part of a training's run key where it is not "1": a change that moves it
# retrains that model's runs (and re-evaluates them) and keeps the other model's keys.
# segnn "2": the gated tensor products start from N(0, s^2), as LagrangeBench's.
MODEL_VERSIONS = {"gns": "1", "segnn": "2"}
