"""Benchmark scoring: answer cleaning, exact match, captioning metrics and LLM-Match.

`pipeline.metrics.score.score` is the entry point used by `splattalk score` and `evaluate`.
"""
