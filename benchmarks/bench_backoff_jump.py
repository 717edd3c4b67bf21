"""The delay inverse's jump limit on the detector's back-off steps (``backoff_jump``, issues 11 and 13): validation.

    python benchmarks/bench_backoff_jump.py [--values 0.002,0.005,0.01,0.02,0.05] [--parts open,world,freq,loop]
        [--no-write]

At a fault's onset the faulty readings reach the TDFNN a step or two before the detector removes them, and the
peer test backs off meanwhile (its consensus is no posture of the healthy leg). The net's output steps up at the
onset and back at the removal, and the delay inverse turns both steps into a swing of up to ``inverse_cap``
(`make demo` showed one of 27 deg at 10 s). ``backoff_jump`` limits the step the inverse amplifies on back-off
steps (``EstimatorConfig.backoff_jump``). Each value is weighed against ``backoff_jump`` 0 (the `original`
estimator before it took the option; the other options as shipped) with ``bench_handover.py``'s parts, on
validation data only: open loop (Table 2's cells, Consecutive and its segments, the Offset sweep at 50 / 80 / 90 %),
the world (held and loaded trials), the frequency response (seed 199), and the PID loop (healthy and each 30 %
paper fault from 10 s, tuning seeds 1000-1003 and validation episodes 100-109, paired by episode).

The section ``backoff-jump`` of RESULTS.md is written only when every part ran.
"""

from __future__ import annotations

import argparse

import torch
from bench_handover import frequency, loop, open_loop, world

from _results import chosen_parts, section, update_section
from policies.pid import GAINS_FILE
from testbed.experiments.artifacts import load_estimator

PARTS = ("open", "world", "freq", "loop")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--values", default="0.002,0.005,0.01,0.02,0.05")
    parser.add_argument("--parts", default=",".join(PARTS))
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    parts = chosen_parts(parser, args.parts, PARTS)
    try:
        values = [float(v) for v in args.values.split(",") if v]
    except ValueError:
        parser.error(f"--values takes comma-separated numbers, got {args.values!r}")
    if not values or any(v <= 0 for v in values):
        parser.error("--values needs numbers > 0 (0 is the baseline row)")
    torch.set_num_threads(1)
    shipped = load_estimator(None, "original")
    base = shipped.with_options(backoff_jump=0.0)
    variants = {"backoff_jump 0": base, **{f"backoff_jump {v:g}": base.with_options(backoff_jump=v) for v in values}}
    blocks = []
    if "open" in parts:
        blocks.append(open_loop(variants))
    if "world" in parts:
        blocks.append(world(variants))
    if "freq" in parts:
        blocks.append(frequency(variants))
    if "loop" in parts:
        blocks.append(loop({k: (v, GAINS_FILE) for k, v in variants.items()}))
    command = "python benchmarks/bench_backoff_jump.py" + (
        "" if args.values == parser.get_default("values") else f" --values {args.values}"
    )
    text = section(
        "The inverse's jump limit where the detector backs off (`backoff_jump`, issues 11, 13): validation",
        command,
        [
            f"- The shipped `original` estimator (shipped `backoff_jump` {shipped.config.backoff_jump:g}) with each "
            "`backoff_jump`; row 0 is the estimator before the option. Validation data only."
        ],
        blocks,
    )
    print(text)
    if not args.no_write and parts == list(PARTS):
        update_section("backoff-jump", text)


if __name__ == "__main__":
    main()
