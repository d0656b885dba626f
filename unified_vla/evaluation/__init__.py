"""Closed-loop evaluation: success rates with confidence intervals, per-instruction breakdowns."""
