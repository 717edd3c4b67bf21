"""Write a model's shipped estimator with the output predictor (issue 11), as chosen on validation.

    python benchmarks/ship_output_predictor.py --model rflb --params 1/2/0.3/inverse [--out PATH]

The artifact's own estimator (its delay inverse's, if the file already holds a predictor) is wrapped in
:class:`estimators.PredictedEstimator` with the excitation model ``bench_output_predictor.py`` fits (training data
only) and the given noise, and written over ``testbed/data/estimator_<model>.pt`` (or ``--out``), atomically.
The choice behind ``--params`` is in the section ``output-predictor-<model>`` of RESULTS.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench_output_predictor import TRAIN_SEEDS, excitation_model, predictor_params

from estimators import PredictedEstimator, load_artifact, save_artifact
from testbed import DATA_DIR


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, choices=("original", "rflb"))
    ap.add_argument("--params", required=True, help="process/measurement/bias[/delayed|inverse], as the bench's")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    path = DATA_DIR / f"estimator_{args.model}.pt"
    shipped = load_artifact(path)
    base = shipped.base if isinstance(shipped, PredictedEstimator) else shipped
    params = predictor_params(args.params)
    model = excitation_model(args.model)
    note = {
        "params": args.params,
        "fit": f"ExcitationModel.fit on {len(TRAIN_SEEDS)} excited PID loops (training episode seeds "
        f"{TRAIN_SEEDS[0]}-{TRAIN_SEEDS[-1]}) and the training set's LSTM babbling",
        "chosen": "on validation: benchmarks/RESULTS.md, section output-predictor-" + args.model,
        "command": f"python benchmarks/ship_output_predictor.py --model {args.model} --params {args.params}",
    }
    out = save_artifact(
        Path(args.out) if args.out else path, PredictedEstimator(base, model, params), {"output_predictor": note}
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
