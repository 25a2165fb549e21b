"""Many runs at once: the simulation-backend seam and its MuJoCo backend, the rollout of N slots,
the batch runner, the expert-learner mixture, dataset generation and the Ray scale-out."""
