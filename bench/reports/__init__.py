"""Tables and figures from a pipeline's results.json (and the run store for per-step data)."""
