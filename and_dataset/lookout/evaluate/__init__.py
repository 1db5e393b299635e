"""Evaluation (paper section 5): metrics, baselines, A*, people providers for ``Col_dyn``,
the evaluation of methods on a split and its report."""
