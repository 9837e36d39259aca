"""Evaluation (paper §5): the end-to-end browser benchmark, its plots, the training figures."""
