"""The 'replanning' expert's generation rate against the 'smooth' expert's, on the same
ring-goal starts (the speed issue's measure), rounds interleaved so both see the same machine.

    python tools/expert_rates.py --runs 100 --rounds 2 --json docs/benchmarks/expert_rates.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    from marxbot_mj.data.provenance import provenance
    from marxbot_mj.episode.rules import EpisodeConfig
    from marxbot_mj.episode.runs import GenerateConfig
    from marxbot_mj.runner.generate import generate

    rates: dict[str, list[float]] = {"smooth": [], "replanning": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            for expert in rates:
                episode = EpisodeConfig(task="ring_goal", station="poly", expert=expert)
                out = Path(tmp) / f"{expert}-{k}"
                summary = generate(GenerateConfig(episode, runs=args.runs, seed=0), out,
                                   progress=False)  # fmt: skip
                rates[expert].append(summary["control_steps_per_s"])
    ratios = [r / s for r, s in zip(rates["replanning"], rates["smooth"], strict=True)]
    record = {**provenance(), "runs": args.runs, "control_steps_per_s": rates,
              "replanning_over_smooth": ratios,
              "median_ratio": statistics.median(ratios)}  # fmt: skip
    from marxbot_mj.data.output import publish_record

    publish_record(record, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
