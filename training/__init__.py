"""Learning from the expert: the paper's networks, their training, metrics and benchmarks.

Modules (each imported on its own, so `import training` loads no torch):
`models` (networks), `data` (dataset splits as tensors), `train` (`marxbot-mj train`),
`checkpoint` (self-describing safetensors checkpoints), `metrics`, `figures`,
`policy` (a checkpoint as a closed-loop policy), `bench` (`marxbot-mj bench train`).
See docs/TRAINING.md.
"""
