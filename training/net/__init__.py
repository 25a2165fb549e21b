"""Policies as networks: their configs, model classes, the CPU convolution path and checkpoints."""
