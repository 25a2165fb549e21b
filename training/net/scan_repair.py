"""Lost returns filled in before the network sees the scan (ours, `--repair-gaps K`).

A ray that returns nothing reads as the scanner's no-hit (the range limit, grey), which a
network cannot tell from open space; one lost ray in fifty halved the released controllers'
dockings (docs/ROBUSTNESS.md). A run of at most K no-hit rays with a hit on either side, the
two hits within `SAME_SURFACE` of each other's range and of the range limit no nearer than that,
is taken for lost returns on one surface and filled in by interpolating range and colour between
the two hits. Open space is never bounded so: a real no-hit run lies beyond an object's edge,
with a far or no hit on one side, or where a surface passes beyond the range limit.
Part of the network's input transform (in the checkpoint, in the exported ONNX file).
"""

from __future__ import annotations

import torch

from marxbot_mj.world import constants as C

SAME_SURFACE = 0.10  # m between the hits that bound a gap (ours: ~3 rays along a wall at 1.5 m)
DISTANCE = 3  # the range channel of a (B, 4, 180) scan


def repair_gaps(scan: torch.Tensor, max_gap: int) -> torch.Tensor:
    """(B, 4, 180) scan (R, G, B in [0, 1], distance m) with every gap of 1..`max_gap` no-hit
    rays between two hits on one surface filled by linear interpolation (rays wrap round)."""
    if max_gap <= 0:
        return scan
    miss = scan[:, DISTANCE] >= C.SCAN_RANGE
    hit = ~miss
    out = scan
    for gap in range(1, max_gap + 1):
        # Gaps of exactly `gap` rays starting at ray i: rays i .. i+gap-1 lost, i-1 and i+gap hit.
        start = hit.roll(1, dims=1) & hit.roll(-gap, dims=1)
        for k in range(gap):
            start = start & miss.roll(-k, dims=1)
        if not bool(start.any()):
            continue
        left, right = scan.roll(1, dims=2), scan.roll(-gap, dims=2)  # the bounding hits, at i
        near, far = left[:, DISTANCE], right[:, DISTANCE]
        close = (near - far).abs() < SAME_SURFACE
        # Within the range limit by as much: a surface curving away past 1.5 m really returns
        # nothing between two hits near the limit.
        inside = torch.maximum(near, far) < C.SCAN_RANGE - SAME_SURFACE
        start = start & close & inside
        for k in range(gap):
            t = (k + 1) / (gap + 1)
            value = (left + (right - left) * t).roll(k, dims=2)  # ray i+k's value, at i+k
            out = torch.where(start.roll(k, dims=1)[:, None], value, out)
    return out
