"""Write a model's shipped estimator with other runtime options (detection or output filter), as chosen on validation.

    python benchmarks/ship_detection_options.py --model rflb --set offset_ref_max=0.4 --set offset_warm=60 \
        --chosen "RESULTS.md section keep-offsets-anchor" [--out PATH]

The artifact's estimator (with its output predictor, if it has one) gets the options through ``with_options``
(only runtime fields: the detection's and the output filter's; the nets stay bit for bit) and is written over
``testbed/data/estimator_<model>.pt`` (or ``--out``), atomically. The metadata records the options, what they
replaced and where the choice is measured (``--chosen``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from estimators import load_artifact, save_artifact
from estimators.config import DETECTION_FIELDS, OUTPUT_FIELDS
from testbed import DATA_DIR


def parse_option(spec: str) -> tuple[str, object]:
    """``name=value`` of a runtime option, typed as the field is (``replace`` and ``common_mode`` are words)."""
    name, sep, value = spec.partition("=")
    if not sep or not name or not value:
        raise ValueError(f"--set takes name=value, got {spec!r}")
    if name not in DETECTION_FIELDS + OUTPUT_FIELDS:
        raise ValueError(f"{name!r} is not a runtime option; choose from {sorted(DETECTION_FIELDS + OUTPUT_FIELDS)}")
    if name in ("replace", "common_mode"):
        return name, value
    if value in ("true", "false"):
        return name, value == "true"
    try:
        number = float(value)
    except ValueError:
        raise ValueError(f"option {name} needs a number, got {value!r}") from None
    return name, int(number) if number.is_integer() and "." not in value else number


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, choices=("original", "rflb", "six_muscle"))
    ap.add_argument("--set", action="append", required=True, help="name=value (repeatable)")
    ap.add_argument("--chosen", required=True, help="where the choice is measured (a RESULTS.md section)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    try:
        options = dict(parse_option(s) for s in args.set)
    except ValueError as err:
        ap.error(str(err))
    path = DATA_DIR / f"estimator_{args.model}.pt"
    shipped = load_artifact(path)
    config = shipped.config
    try:
        estimator = shipped.with_options(**options)
    except ValueError as err:
        ap.error(str(err))
    note = {
        "options": options,
        "before": {name: getattr(config, name) for name in options},
        "chosen": args.chosen,
        "command": "python benchmarks/ship_detection_options.py --model " + args.model
        + "".join(f" --set {s}" for s in args.set) + f' --chosen "{args.chosen}"',
    }  # fmt: skip
    history = list(shipped.metadata.get("runtime_options", []))
    out = save_artifact(Path(args.out) if args.out else path, estimator, {"runtime_options": [*history, note]})
    print(f"wrote {out}: " + ", ".join(f"{k} {note['before'][k]} -> {v}" for k, v in options.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
