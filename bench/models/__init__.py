"""Learned surrogate models (flax.linen): the built-in GNS and SEGNN, and the registry that
resolves a model name, a built-in's or a researcher's `package.module:factory`
(bench.models.registry)."""

from bench.models.registry import BUILTIN_VERSIONS as MODEL_VERSIONS  # noqa: F401 (re-exported)
