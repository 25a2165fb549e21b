"""On-line augmentation: the scan-side perturbations of `marxbot_mj.episode.perturbations`
applied to each training batch afresh (cheap: no simulation), drawn from the run's shuffling
generator, so a run is reproduced (and resumed) bit for bit.

Only what changes the scan can be learned this way; a perturbation that changes what the right
command is (lag, wheel gains) needs runs played under it: `dagger` with the same option.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from marxbot_mj.episode.perturbations import SECTOR_RAYS
from marxbot_mj.world import constants as C
from marxbot_mj.world.scanner import MISS

if TYPE_CHECKING:
    import torch

AUGMENTABLE = ("scan_noise", "scan_noise_proportional", "ray_dropout", "sector_dropout",
               "colour_noise")  # fmt: skip


def check_augment(levels: dict[str, float]) -> None:
    """Refuse perturbations augmentation cannot teach, with what to do instead."""
    other = sorted(set(levels) - {*AUGMENTABLE, "perturbation_levels"})
    if other:
        raise ValueError(
            f"{', '.join(other)} cannot be learned by augmenting scans (they change what the "
            "right command is, or are not scan noise): train on runs played under them "
            "(`marxbot-mj dagger` with the same options); `train` augments "
            f"{', '.join(AUGMENTABLE)}"
        )


def augment_batch(
    scan: torch.Tensor,
    levels: dict[str, float],
    generator: torch.Generator,
    uniform: bool = False,
) -> torch.Tensor:
    """(B, 4, 180) scan batch (R, G, B in [0, 1], distance m) as a perturbed scanner would
    report them: range noise on the hits, each hit's colour scaled per ray, rays (and sectors)
    returning nothing, read as the scanner's no-hit. `uniform`: each sample's levels are the
    given ones, each times its own draw of U(0, 1) (a domain-randomised batch, the clean scan
    included), as `perturbation_levels="uniform"` draws a run's levels."""
    levels = {k: v for k, v in levels.items() if k != "perturbation_levels"}
    if not levels:
        return scan
    import torch

    device, shape = scan.device, (scan.shape[0], scan.shape[2])
    if uniform:  # one factor per sample and level; (B, 1) broadcasts over the rays
        levels = {
            k: v * torch.rand((shape[0], 1), generator=generator, device=device)
            for k, v in levels.items()
        }
    rgb, distance = scan[:, :3], scan[:, 3]
    hit = distance < C.SCAN_RANGE
    sigma = levels.get("scan_noise", 0.0) + levels.get("scan_noise_proportional", 0.0) * distance
    if torch.is_tensor(sigma) or sigma:
        noise = torch.randn(shape, generator=generator, device=device) * sigma
        distance = torch.where(hit, (distance + noise).clamp(0.0, C.SCAN_RANGE), distance)
    if "colour_noise" in levels:
        c = levels["colour_noise"]
        gain = 1 + (2 * torch.rand(shape, generator=generator, device=device) - 1) * c
        rgb = torch.where(hit[:, None], (rgb * gain[:, None]).clamp(0.0, 1.0), rgb)
    lost = torch.zeros(shape, dtype=torch.bool, device=device)
    if "ray_dropout" in levels:
        lost |= torch.rand(shape, generator=generator, device=device) < levels["ray_dropout"]
    if "sector_dropout" in levels:
        chance = torch.rand((shape[0], 1), generator=generator, device=device)
        start = torch.randint(C.SCAN_RAYS, (shape[0],), generator=generator, device=device)
        rays = (start[:, None] + torch.arange(SECTOR_RAYS, device=device)) % C.SCAN_RAYS
        sector = torch.zeros(shape, dtype=torch.bool, device=device)
        sector.scatter_(1, rays, True)
        lost |= sector & (chance < levels["sector_dropout"])
    if lost.any():
        miss = torch.as_tensor(MISS / 255.0, dtype=scan.dtype, device=device)[None, :, None]
        rgb = torch.where(lost[:, None], miss, rgb)
        distance = torch.where(lost, torch.full_like(distance, C.SCAN_RANGE), distance)
    return torch.cat([rgb, distance[:, None]], dim=1)
