"""The version of the metrics' numerics, part of every evaluation's run key.

Bumped whenever an implementation change moves a metric's values (a new solver, a new
tolerance), so that evaluations stored by older code are recomputed while trainings, whose keys
do not carry it, are kept. History: "1" ott-jax online Sinkhorn at marginal error 1e-4;
"2" the fused solver of bench.metrics.sinkhorn at 1e-5; "3" its xy problem Anderson-accelerated
(values move by ~1e-6 relative) and the density metrics on bench's cell list (pair order, round-off);
"4" one step numbering in an evaluation's files (rollout steps 1..n beside their dataset frames, the
first diverged step 1-based) and a self-contained rollout.npz.
"""

METRICS_VERSION = "4"
