"""Flow metrics (issue 2)."""
