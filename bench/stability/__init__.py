"""`bench stability`: numerical stability on stiff and extreme cases (see report.py)."""
