"""What the real sensor and motors do that a perfect simulation does not: the perturbations of an
episode, defined once (docs/ROBUSTNESS.md gives each model and where its levels come from).

`Perturbations` holds every option (an `EpisodeConfig` is one, so `EpisodeConfig(ray_dropout=
0.05)` works and the command line offers each as `--ray-dropout` etc.); `RunNoise` holds one
run's generators, each perturbation drawing from its own stream of (seed, run), so a run's
perturbations are the same whichever way it is played and whatever else is switched on. Two
sides:

* the scan (`perturb_scan`): the scanner's mount yawed by a per-run offset (applied to the pose
  the scan is cast from), a per-run range bias and scale, Gaussian range noise (absolute and
  proportional to the range), rays returning nothing (independent, in sectors, at grazing
  incidence) and each hit's colour scaled per ray;
* the motors (`perturb_command`): a per-run left/right gain bias, per-step multiplicative noise
  and commands applied some control steps late.

The world's variants are options here too (`station_scale`, `station_palette`, `distractors`),
played by `variants.py`: the scale is compiled into the model, the palette and distractors are
drawn per run.

A ray that returns nothing reads as the scanner's no-hit: the range limit and grey. The expert
is omniscient and is not perturbed: it plans on the true poses (and, to search, on the clean
scan), so its labels stay correct under every perturbation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from marxbot_mj.world import constants as C
from marxbot_mj.world import variants
from marxbot_mj.world.scanner import MISS

GRAZING = math.radians(75)  # incidence beyond which a grazing ray may return nothing (ours)
SECTOR_RAYS = 10  # rays (20 degrees) a sector dropout blanks (ours)
GROUP = "perturbations"  # their section of a command's --help
PALETTES = (*variants.PALETTES, "random")  # random: one of the others drawn per run


def _level(help_text: str, what: str, below: float = 1.0, **more) -> dict:
    return {"help": help_text, "low": 0, "below": below, "what": what, "group": GROUP, **more}


@dataclass(frozen=True)
class Perturbations:
    """The perturbation options of an episode; all off by default (the paper's perfect world,
    except its wheel noise, which the paper's Enki applied and our default leaves off)."""

    wheel_noise: float = field(
        default=0.0,
        metadata=_level("multiplicative uniform noise on each wheel command, drawn every step, "
                        "e.g. 0.02 (Enki's +-2 %)", "a number"),
    )  # fmt: skip
    scan_noise: float = field(
        default=0.0,
        metadata=_level("standard deviation (m) of Gaussian noise on the distance of each ray "
                        "that hits", "a standard deviation (m)"),
    )  # fmt: skip
    scan_noise_proportional: float = field(
        default=0.0,
        metadata=_level("standard deviation of Gaussian range noise as a fraction of the "
                        "range, added to --scan-noise", "a fraction"),
    )  # fmt: skip
    range_bias: float = field(
        default=0.0,
        metadata=_level("per-run range offset (m), drawn U(-b, b): a calibration error",
                        "a distance (m)", below=0.5),
    )  # fmt: skip
    range_scale: float = field(
        default=0.0,
        metadata=_level("per-run range scale error, each hit times 1 + U(-s, s)", "a fraction",
                        below=0.5),
    )  # fmt: skip
    ray_dropout: float = field(
        default=0.0,
        metadata=_level("fraction of rays per scan, independently, that return nothing "
                        "(read as the scanner's no-hit)", "a fraction"),
    )  # fmt: skip
    sector_dropout: float = field(
        default=0.0,
        metadata=_level(f"chance per scan that a {SECTOR_RAYS}-ray sector returns nothing "
                        "(an occluded or dirty window)", "a probability", below=1.0001),
    )  # fmt: skip
    grazing_dropout: float = field(
        default=0.0,
        metadata=_level(f"chance that a ray meeting a surface beyond "
                        f"{math.degrees(GRAZING):.0f} degrees of incidence returns nothing",
                        "a probability", below=1.0001),
    )  # fmt: skip
    colour_noise: float = field(
        default=0.0,
        metadata=_level("each hit's RGB times U(1 - c, 1 + c), per ray and step", "a fraction"),
    )  # fmt: skip
    station_brightness: float = field(
        default=1.0,
        metadata={"help": "every colour the scanner sees times this (0.8: a station 20 % "
                  "darker, as under other lighting or paint)", "above": 0, "high": 2.0,
                  "what": "a factor", "group": GROUP},
    )  # fmt: skip
    mount_yaw: float = field(
        default=0.0,
        metadata=_level("per-run yaw offset (rad) of the scanner's mount, drawn U(-m, m)",
                        "an angle (rad)", below=0.5),
    )  # fmt: skip
    wheel_bias: float = field(
        default=0.0,
        metadata=_level("per-run gain of each wheel, 1 + U(-b, b) (unequal wheels or "
                        "motors: does not average out)", "a fraction", below=0.5),
    )  # fmt: skip
    lag_steps: int = field(
        default=0,
        metadata={"help": "commands applied this many control steps (0.1 s) late; the robot "
                  "stands still for the first ones", "low": 0, "high": 20,
                  "what": "a number of control steps", "group": GROUP},
    )  # fmt: skip
    perturbation_levels: str = field(
        default="fixed",
        metadata={"help": "the levels a run plays: the given ones (fixed), or each drawn per "
                  "run from between none and the given one (uniform: domain-randomised runs; "
                  "in `train`, per sample of the augmentation); lag, starts and the world's "
                  "variants are not drawn", "choices": ("fixed", "uniform"), "what": "a draw",
                  "group": GROUP},
    )  # fmt: skip
    start_radius: float = field(
        default=C.INITIAL_RADIUS,
        metadata={"help": "radius (m) of the disc round the goal that uniform starts are drawn "
                  "from (the paper's 1.8)", "above": 0, "high": 3.5, "what": "a distance (m)",
                  "group": GROUP},
    )  # fmt: skip
    station_scale: float = field(
        default=1.0,
        metadata={"help": "the station scaled about its origin by this factor (one compiled "
                  "model per value; the Task 1 goal moves with it)", "low": variants.SCALES[0],
                  "high": variants.SCALES[1], "group": GROUP,
                  "what": "a factor (the experts plan round the reference station, safe so far)"},
    )  # fmt: skip
    station_palette: str = field(
        default="reference",
        metadata={"help": "the station's parts repainted per run: darker, lighter, swapped "
                  "parts (a one-colour station: its channels), or one of them drawn per run "
                  "(random)", "choices": PALETTES, "what": "palette", "group": GROUP},
    )  # fmt: skip
    distractors: int = field(
        default=0,
        metadata={"help": "objects placed per run off the expert's way (a crate, a bin or a "
                  "station-coloured piece, drawn per run) that the scanner sees and the robot "
                  "can hit", "low": 0, "high": variants.MAX_DISTRACTORS,
                  "what": f"a number of objects in [0, {variants.MAX_DISTRACTORS}]",
                  "group": GROUP},
    )  # fmt: skip

    def perturbed(self) -> dict[str, float]:
        """The options that differ from a perfect world (what datasets and metrics record)."""
        return {
            f.name: getattr(self, f.name)
            for f in fields(Perturbations)
            if getattr(self, f.name) != f.default
        }


PERTURBATION_FIELDS = tuple(f.name for f in fields(Perturbations))
# Recorded in every episode dict as before (older datasets and checkpoints carry them); the
# others only where they are on, so a perfect world's config reads as it always has.
ALWAYS_RECORDED = ("wheel_noise", "scan_noise")
_STREAMS = {  # each perturbation's stream of (seed, run, k); 1 and 2 as before they had a module
    "wheel_noise": 1, "scan_noise": 2, "ray_dropout": 3, "colour_noise": 4, "wheel_bias": 5,
    "range": 6, "mount_yaw": 7, "sector_dropout": 8, "grazing_dropout": 9, "distractors": 10,
    "station_palette": 11, "perturbation_levels": 12,
}  # fmt: skip
# The levels `perturbation_levels="uniform"` draws per run, each on its own: U(0, 1) times the
# given level (brightness: its distance from 1). All are drawn, on or off, so a run's draws do
# not depend on which perturbations are on.
DRAWN_LEVELS = (
    "wheel_noise", "scan_noise", "scan_noise_proportional", "range_bias", "range_scale",
    "ray_dropout", "sector_dropout", "grazing_dropout", "colour_noise", "station_brightness",
    "mount_yaw", "wheel_bias",
)  # fmt: skip


def stream(seed: int, run: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, run, _STREAMS[name]]))


def run_levels(p: Perturbations, seed: int, run: int) -> Perturbations:
    """The levels run `run` plays: `p`'s own, or under `perturbation_levels="uniform"` each
    drawn from its run's stream between none and `p`'s."""
    if p.perturbation_levels != "uniform":
        return p
    u = stream(seed, run, "perturbation_levels").uniform(size=len(DRAWN_LEVELS))
    drawn = {name: float(getattr(p, name) * k) for name, k in zip(DRAWN_LEVELS, u, strict=True)}
    k = u[DRAWN_LEVELS.index("station_brightness")]
    drawn["station_brightness"] = float(1 + (p.station_brightness - 1) * k)
    return replace(p, **drawn)


class RunNoise:
    """One run's generators and per-run draws (None / neutral where a perturbation is off);
    `levels`: the perturbations at this run's levels (`run_levels`)."""

    def __init__(self, p: Perturbations, seed: int, run: int):
        p = self.levels = run_levels(p, seed, run)
        on = p.perturbed()
        # The station's part colours and the distractors of the run (`variants`), if any.
        self.palette: np.ndarray | None = None
        self.layout = None
        self.rng = {
            name: stream(seed, run, name)
            for name in ("wheel_noise", "scan_noise", "ray_dropout", "colour_noise",
                         "sector_dropout", "grazing_dropout")
            if name in on
        }  # fmt: skip
        if p.scan_noise_proportional and "scan_noise" not in self.rng:
            self.rng["scan_noise"] = stream(seed, run, "scan_noise")
        gain = stream(seed, run, "wheel_bias").uniform(-1, 1, 2) if p.wheel_bias else np.zeros(2)
        self.wheel_gain = 1 + gain * p.wheel_bias
        bias, scale = stream(seed, run, "range").uniform(-1, 1, 2) if (
            p.range_bias or p.range_scale
        ) else (0.0, 0.0)  # fmt: skip
        self.range_bias, self.range_scale = bias * p.range_bias, 1 + scale * p.range_scale
        yaw = stream(seed, run, "mount_yaw").uniform(-1, 1) if p.mount_yaw else 0.0
        self.mount_yaw = yaw * p.mount_yaw


def _incidence(distance: np.ndarray) -> np.ndarray:
    """(180,) angle between each ray and the surface normal it meets, estimated from its
    neighbours' ranges (the scanner reports no normals): a surface whose range changes fast
    along the sweep is met at grazing incidence."""
    step = 2 * math.pi / C.SCAN_RAYS
    slope = (np.roll(distance, -1) - np.roll(distance, 1)) / (2 * step * np.maximum(distance, 1e-6))
    return np.arctan(np.abs(slope))


def perturb_scan(
    distance: np.ndarray, colour: np.ndarray, noise: RunNoise
) -> tuple[np.ndarray, np.ndarray]:
    """One run's scan (180,) float32 and (180, 3) uint8 as the perturbed scanner reports it.
    Each random perturbation draws a fixed number of values per step, hit or not, so a run's
    streams do not depend on what it saw. The levels are the run's own (`noise.levels`)."""
    p = noise.levels
    hit = distance < C.SCAN_RANGE
    d = distance.copy()  # float32 throughout, as the range noise always was
    moved = False
    if noise.range_bias or noise.range_scale != 1:
        d[hit] = d[hit] * np.float32(noise.range_scale) + np.float32(noise.range_bias)
        moved = True
    if "scan_noise" in noise.rng:
        if p.scan_noise_proportional:
            sigma = np.float32(p.scan_noise) + np.float32(p.scan_noise_proportional) * d
            draw = noise.rng["scan_noise"].normal(0.0, 1.0, C.SCAN_RAYS).astype(np.float32) * sigma
        else:
            draw = noise.rng["scan_noise"].normal(0.0, p.scan_noise, C.SCAN_RAYS).astype(np.float32)
        d[hit] = d[hit] + draw[hit]
        moved = True
    if moved:
        d[hit] = np.clip(d[hit], 0.0, C.SCAN_RANGE)
    lost = np.zeros(C.SCAN_RAYS, bool)
    if "ray_dropout" in noise.rng:
        lost |= noise.rng["ray_dropout"].uniform(size=C.SCAN_RAYS) < p.ray_dropout
    if "sector_dropout" in noise.rng:
        chance, start = noise.rng["sector_dropout"].uniform(size=2)
        if chance < p.sector_dropout:
            lost[(int(start * C.SCAN_RAYS) + np.arange(SECTOR_RAYS)) % C.SCAN_RAYS] = True
    if "grazing_dropout" in noise.rng:
        chance = noise.rng["grazing_dropout"].uniform(size=C.SCAN_RAYS)
        lost |= hit & (_incidence(distance) > GRAZING) & (chance < p.grazing_dropout)
    colour = colour.copy()
    if p.station_brightness != 1:
        colour[hit] = np.clip(np.round(colour[hit] * p.station_brightness), 0, 255).astype(np.uint8)
    if "colour_noise" in noise.rng:
        gain = noise.rng["colour_noise"].uniform(1 - p.colour_noise, 1 + p.colour_noise,
                                                 C.SCAN_RAYS)  # fmt: skip
        scaled = np.clip(np.round(colour[hit] * gain[hit, None]), 0, 255).astype(np.uint8)
        colour[hit] = scaled
    d[lost] = C.SCAN_RANGE
    colour[lost] = MISS
    return d, colour


def scans_are_perturbed(p: Perturbations) -> bool:
    on = p.perturbed()
    return any(k in on for k in (
        "scan_noise", "scan_noise_proportional", "range_bias", "range_scale", "ray_dropout",
        "sector_dropout", "grazing_dropout", "colour_noise", "station_brightness",
    ))  # fmt: skip


def perturb_command(command: np.ndarray, noise: RunNoise) -> np.ndarray:
    """One run's (2,) clipped command as the motors apply it: its wheels' gains, then the
    per-step noise (lag is the caller's queue: `CommandQueue`)."""
    p = noise.levels
    applied = command * noise.wheel_gain
    if "wheel_noise" in noise.rng:
        applied = applied * (1 + noise.rng["wheel_noise"].uniform(-1, 1, 2) * p.wheel_noise)
    return applied


class CommandQueue:
    """Commands applied `lag` control steps late, for N slots: a slot's first `lag` steps apply
    zero (the robot stands still until its first command arrives)."""

    def __init__(self, n: int, lag: int):
        self.lag = lag
        self.queue = np.zeros((n, lag, 2))

    def reset(self, slots: np.ndarray) -> None:
        self.queue[slots] = 0.0

    def push(self, command: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(N, 2) the commands applied now: each running row's command of `lag` steps ago."""
        if not self.lag:
            return command
        applied = command.copy()
        applied[rows] = self.queue[rows, 0]
        self.queue[rows] = np.concatenate([self.queue[rows, 1:], command[rows, None]], axis=1)
        return applied
