"""The estimator's speed and its detector's false alarms (issue 4).

- streaming `step` latency (both nets, one core): median and 99th percentile over 2,000 steps;
- `estimate` over one 100 s trial (1,000 steps x 40 sensors);
- the detector's false-alarm rate on the healthy (Normal) evaluation set, and the Normal RMSE with
  and without fault detection;
- the training time recorded in the artifact.

    python benchmarks/bench_estimator.py [--artifact testbed/data/estimator_original.pt] [--no-write]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from _results import machine, today, update_section
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.evaluation import detection_metrics, rmse_deg
from testbed.experiments.training import load_estimator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="original")
    parser.add_argument("--artifact", default=None, help="estimator artifact (default: the shipped one)")
    parser.add_argument("--data", default="runs/data/original", help="dataset cache")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    artifact = args.artifact or f"testbed/data/estimator_{args.model}.pt"  # how the report names it
    est = load_estimator(args.artifact or "shipped", args.model)  # the shipped one, wherever installed
    data = build_datasets(DatasetConfig(args.model), args.data, progress=False, purposes=("evaluation",))
    trial = data.evaluation[0]

    est.reset()
    lat = []
    for k in range(2000):
        t = time.perf_counter()
        est.step(trial.u[k % trial.n_steps], trial.readings[k % trial.n_steps])
        lat.append(time.perf_counter() - t)
    lat = np.array(lat[100:]) * 1e3
    batch = []
    for _ in range(5):
        t = time.perf_counter()
        est.estimate(trial.u, trial.readings)
        batch.append(time.perf_counter() - t)
    batch_ms = 1e3 * min(batch)

    fa, rm_fd, rm_nofd = [], [], []
    nofd = est.with_options(fault_detection=False)
    for rec in data.evaluation:
        out = est.estimate(rec.u, rec.readings)
        fa.append(detection_metrics(out.zeroed, np.zeros_like(out.zeroed))["false_alarm_rate"])
        rm_fd.append(rmse_deg(out.angles, rec.angles)[-1])
        rm_nofd.append(rmse_deg(nofd.estimate(rec.u, rec.readings).angles, rec.angles)[-1])
    meta = dict(getattr(est, "metadata", {}) or {})
    summary = meta.get("summary", {})
    train_s = sum(summary.get(k, 0.0) for k in ("seconds_lstm", "seconds_tdfnn"))
    p99, p50 = np.percentile(lat, 99), np.median(lat)
    body = "\n".join(
        [
            "## Estimator speed and false alarms (issue 4)",
            "",
            f"- Date: {today()}; machine: {machine()}",
            f"- Command: `python benchmarks/bench_estimator.py --model {args.model}` on `{artifact}`"
            f" (configuration `{meta.get('train_config', {}).get('config', '?')}`)",
            f"- Streaming `step` (both nets, 1 torch thread): median {p50:.3f} ms, p99 {p99:.3f} ms "
            f"(goal p99 < 1 ms: **{'met' if p99 < 1 else 'missed'}**).",
            f"- `estimate` over a 100 s trial ({trial.n_steps} steps x {trial.n_sensors} sensors): {batch_ms:.1f} ms "
            f"(goal < 50 ms: **{'met' if batch_ms < 50 else 'missed'}**).",
            f"- Training on 2 cores: LSTM {summary.get('seconds_lstm', float('nan')):.0f} s + TDFNN "
            f"{summary.get('seconds_tdfnn', float('nan')):.0f} s = {train_s:.0f} s "
            f"(goal < 10 min: **{'met' if train_s < 600 else 'missed'}**); dataset simulation "
            f"{summary.get('seconds_data', float('nan')):.0f} s on top (cached after the first run).",
            f"- Healthy-sensor false-alarm rate on the Normal evaluation set (5 x 100 s, steps >= 50): "
            f"{100 * np.mean(fa):.2f} % of readings (goal < 1 %: **{'met' if np.mean(fa) < 0.01 else 'missed'}**).",
            f"- Normal knee RMSE: {np.mean(rm_fd):.2f} ± {np.std(rm_fd):.2f} deg with fault detection, "
            f"{np.mean(rm_nofd):.2f} ± {np.std(rm_nofd):.2f} deg without (the detector's cost: "
            f"{np.mean(rm_fd) - np.mean(rm_nofd):+.2f} deg).",
        ]
    )
    print(body)
    if not args.no_write:
        update_section("estimator", body)


if __name__ == "__main__":
    main()
