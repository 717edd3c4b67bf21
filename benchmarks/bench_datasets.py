"""Time to build every dataset the paper uses for one model, from an empty cache.

400 s (proprioception) + 1,600 s (LSTM) + 5 x 100 s (evaluation) of simulation with sensors, as
`softleg collect --dataset paper` builds them. Writes the "datasets" section of benchmarks/RESULTS.md.

    python benchmarks/bench_datasets.py [--model original] [--workers 2] [--no-write]
"""

from __future__ import annotations

import argparse
import tempfile
import time

from _results import machine, today, update_section
from testbed.datasets import DatasetConfig, build_datasets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="original")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    config = DatasetConfig(args.model)
    simulated = config.proprioception_seconds + config.lstm_seconds + config.eval_trials * config.eval_seconds
    with tempfile.TemporaryDirectory() as cache:
        start = time.perf_counter()
        build_datasets(config, cache, workers=args.workers, progress=False)
        wall = time.perf_counter() - start
    goal = wall < 60.0
    body = "\n".join(
        [
            "## Building the paper's datasets (issue 3)",
            "",
            f"- Date: {today()}; machine: {machine()}",
            f"- Command: `python benchmarks/bench_datasets.py --model {args.model} --workers {args.workers}`",
            f"- `{args.model}`: {simulated:.0f} s of simulation with sensors (400 s + 1,600 s + 5 x 100 s) "
            f"from an empty cache in **{wall:.1f} s** wall time on {args.workers} worker processes "
            f"({simulated / wall:.0f}x real time overall).",
            f"- Goal: under 1 minute: **{'met' if goal else 'missed'}**.",
        ]
    )
    print(body)
    if not args.no_write:
        update_section("datasets", body)


if __name__ == "__main__":
    main()
