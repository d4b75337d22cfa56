"""Evaluator metric and table layer: episode records -> paper metrics -> tables/plots.

``plots`` is not imported here so that the package works without matplotlib.
"""

from alas.eval.metrics import CellMetrics, SeedMetrics, Stat, aggregate, per_seed, summarize
from alas.eval.records import EpisodeRecord, RecordError, read_jsonl, write_jsonl

__all__ = [
    "CellMetrics",
    "EpisodeRecord",
    "RecordError",
    "SeedMetrics",
    "Stat",
    "aggregate",
    "per_seed",
    "read_jsonl",
    "summarize",
    "write_jsonl",
]
