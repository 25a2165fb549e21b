"""Fitting a network to a dataset: data loading, targets, the training loop, its run folder and
report."""
