"""Benchmarks: one module per ``animepipe bench NAME``, each with ``run(args) -> dict``.

Each benchmark compares against a baseline measured in the same run where the issue asks
for one, and returns plain numbers (JSON-serialisable).
"""
