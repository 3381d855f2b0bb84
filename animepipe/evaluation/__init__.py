"""Evaluation: held-out regression, baselines, the reference comparison, report figures."""
