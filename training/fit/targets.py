"""What the network learns to output, and the scale it learns it in.

A loss on the two wheel speeds weighs the angular velocity very little: with L = 0.15 m,
MSE(l, r) = 2 MSE(v) + (L²/2) MSE(omega), so an error of 1 rad/s costs as much as one of 0.075
m/s. Standardising the targets as (v, omega), with the training split's mean and spread, gives
both halves their weight. The network is trained to output the standardised
targets and, when saved for use, the inverse map is folded into its last layer, so every
checkpoint's network outputs wheel speeds (m/s) whatever it was trained in.
"""

from __future__ import annotations

import torch

from marxbot_mj.world.constants import AXLE

NORMALISATIONS = ("none", "velocities")


class TargetScale:
    """z = (t A^T - mean) / std for wheel speeds t (N, 2), where A maps (l, r) to (v, omega)
    ('velocities'); 'none' leaves t as it is."""

    def __init__(self, kind: str, target: torch.Tensor | None = None, *, state: dict | None = None):
        if kind not in NORMALISATIONS:
            raise ValueError(f"unknown normalisation {kind!r}; choose one of {NORMALISATIONS}")
        self.kind = kind
        a = torch.eye(2, dtype=torch.float64)
        if kind == "velocities":
            a = torch.tensor([[0.5, 0.5], [-1 / AXLE, 1 / AXLE]], dtype=torch.float64)
        if state is not None:  # float64, as computed: torch.tensor(list) would round to float32
            mean = torch.tensor(state["mean"], dtype=torch.float64)
            std = torch.tensor(state["std"], dtype=torch.float64)
        elif kind == "none" or target is None:
            mean, std = torch.zeros(2, dtype=torch.float64), torch.ones(2, dtype=torch.float64)
        else:
            q = target.double() @ a.T
            mean, std = q.mean(0), q.std(0).clamp_min(1e-9)
        self.a, self.mean, self.std = a, mean.double(), std.double()

    def state(self) -> dict:
        """What a checkpoint stores to rebuild the scale (JSON-ready)."""
        return {"kind": self.kind, "mean": self.mean.tolist(), "std": self.std.tolist()}

    # Wheel commands come as (N, 2), or as (N, 2K) for K commands each (the action-chunking
    # network's targets and fc3: training.net.chunk_net): each pair is scaled alike.

    def to_z(self, wheels: torch.Tensor) -> torch.Tensor:
        if self.kind == "none":
            return wheels
        a, mean, std = (x.to(wheels) for x in (self.a, self.mean, self.std))
        pairs = wheels.reshape(-1, 2)
        return ((pairs @ a.T - mean) / std).reshape(wheels.shape)

    def to_wheels(self, z: torch.Tensor) -> torch.Tensor:
        if self.kind == "none":
            return z
        a_inv, mean, std = (x.to(z) for x in (torch.linalg.inv(self.a), self.mean, self.std))
        return ((z.reshape(-1, 2) * std + mean) @ a_inv.T).reshape(z.shape)

    def _refold(self, state, m: torch.Tensor, shift: torch.Tensor) -> dict[str, torch.Tensor]:
        """A copy of `state` whose fc3 gives m @ y + shift for each pair y of its outputs."""
        out = {k: v.clone() for k, v in state.items()}
        if self.kind == "none":
            return out
        weight, bias = state["fc3.weight"].double(), state["fc3.bias"].double()
        blocks = range(0, len(bias), 2)  # one pair of rows per command, each as a lone fc3's
        weight = torch.cat([m @ weight[k : k + 2] for k in blocks])
        bias = torch.cat([m @ bias[k : k + 2] + shift for k in blocks])
        out["fc3.weight"] = weight.to(state["fc3.weight"].dtype)
        out["fc3.bias"] = bias.to(state["fc3.bias"].dtype)
        return out

    def folded(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A copy of a network's `state_dict` whose last layer (fc3) outputs wheel speeds."""
        a_inv = torch.linalg.inv(self.a)
        return self._refold(state, a_inv @ torch.diag(self.std), a_inv @ self.mean)

    def unfolded(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The inverse of `folded`: a wheel-output network made to output standardised targets
        (to warm-start training from a saved checkpoint)."""
        # z = (w A^T - mean) / std on fc3's output
        return self._refold(state, torch.diag(1 / self.std) @ self.a, -self.mean / self.std)
