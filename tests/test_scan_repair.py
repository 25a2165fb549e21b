"""Lost returns filled in before the network (training/net/scan_repair.py, `--repair-gaps K`):
short gaps on one surface are interpolated, open space and object edges are left alone, real
scans from anywhere round the station are unchanged, and the repair is part of the network."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from marxbot_mj.world import constants as C
from marxbot_mj.world.scanner import MISS
from training.fit.data import scan_features
from training.net.scan_repair import repair_gaps

R = C.SCAN_RANGE


def _wall(distance: float = 0.5, rays: slice = slice(40, 120)) -> torch.Tensor:
    """(1, 4, 180): a red wall at `distance` m on `rays`, nothing elsewhere."""
    scan = torch.zeros(1, 4, 180)
    scan[0, :3] = torch.as_tensor(MISS / 255.0, dtype=torch.float32)[:, None]
    scan[0, 3] = R
    scan[0, 0, rays], scan[0, 1, rays], scan[0, 2, rays], scan[0, 3, rays] = 0.8, 0.1, 0.1, distance
    return scan


def _lose(scan: torch.Tensor, rays) -> torch.Tensor:
    lost = scan.clone()
    lost[0, :3, rays] = torch.as_tensor(MISS / 255.0, dtype=torch.float32)[:, None]
    lost[0, 3, rays] = R
    return lost


def test_a_gap_on_one_surface_is_interpolated_in_range_and_colour():
    wall = _wall()
    wall[0, 3, 40:120] = torch.linspace(0.5, 0.58, 80)  # a wall met at an angle
    for rays in ([70], [70, 71], [70, 71, 72]):
        repaired = repair_gaps(_lose(wall, rays), 3)
        torch.testing.assert_close(repaired, wall, atol=2e-3, rtol=0)
    assert torch.equal(repair_gaps(_lose(wall, [70]), 0), _lose(wall, [70]))  # 0: off


def test_longer_gaps_edges_and_open_space_are_left_alone():
    wall = _wall()
    four = _lose(wall, [70, 71, 72, 73])
    assert torch.equal(repair_gaps(four, 3), four)  # longer than K
    assert torch.equal(repair_gaps(wall, 3), wall)  # the no-hit rays beyond the wall's edges
    two = _wall(0.5, slice(40, 70))
    two[0, 3, 72:120] = 1.0  # a second surface 50 cm behind, after a 2-ray gap: an edge
    two[0, :3, 72:120] = 0.5
    assert torch.equal(repair_gaps(two, 3), two)


def test_gaps_wrap_round_the_scan():
    wall = _wall(0.4, slice(0, 180))
    repaired = repair_gaps(_lose(wall, [179, 0]), 3)
    torch.testing.assert_close(repaired, wall)


@pytest.mark.parametrize("station", ["poly", "mono"])
def test_real_scans_round_the_station_are_unchanged(station, request):
    """Every ray of scans from 300 poses round the station (the scanner's own no-hits, edges
    and the cavity): nothing is filled where nothing was lost."""
    physics = request.getfixturevalue(f"{station}_physics")
    rng = np.random.default_rng(0)
    distances, colours = [], []
    while len(distances) < 300:
        r, a, yaw = rng.uniform(0.2, 1.8), rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi)
        try:  # the cavity and the docking pose included; poses inside the station are refused
            physics.set_robot_pose(r * np.cos(a), r * np.sin(a), yaw)
        except ValueError:
            continue
        d, c = physics.scan()
        distances.append(d)
        colours.append(c)
    scan = torch.from_numpy(scan_features(np.array(distances), np.array(colours))).transpose(1, 2)
    assert float((scan[:, 3] >= R).float().mean()) > 0.2  # the scans hold no-hits to fill
    assert torch.equal(repair_gaps(scan, 3), scan)


def test_the_network_repairs_its_input():
    from training.net.build import build_model
    from training.net.config import ModelConfig

    config = ModelConfig("maxpool", scan_input="inverse", repair_gaps=3)
    assert config.name == "maxpool+inverse+repair3"
    assert ModelConfig.from_dict(config.to_dict()) == config
    torch.manual_seed(0)
    net = build_model(config).eval()
    wall = _wall()
    with torch.no_grad():
        torch.testing.assert_close(net(_lose(wall, [60, 61])), net(wall))
        assert not torch.equal(net(_lose(wall, [60, 61, 62, 63])), net(wall))
