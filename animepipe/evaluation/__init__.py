"""Evaluation: held-out regression, baselines, emotion maps scored on recorded takes, the reference
comparison, report figures."""
