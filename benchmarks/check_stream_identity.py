"""Does this tree's estimator give bit-identical outputs to another commit's (issues 11, 13)?

For a speed-up that must not change a number: runs the shipped artifact's streaming ``step`` (one
stream, with a reset mid-stream), a batch of three streams stepped in subsets and ``estimate`` over
cached trials made faulty (offsets, losses, noise bursts, stuck and gain faults, whole-muscle and
many-sensor shifts that make the peer test back off, and NaN, +-inf, negative and huge readings),
once with this tree's ``estimators`` and once with ``estimators`` of ``--base`` (``git archive``),
and compares every output array byte for byte (angles, zeroed, anomaly, mu, sigma, flagged, the
fractions, vote_cancelled). Exits 1 if any differs.

    python benchmarks/check_stream_identity.py [--base main] [--data runs/data/original] [--steps 1000]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

KEYS = ("angles", "zeroed", "anomaly", "mu", "sigma", "flagged", "flagged_fraction", "zeroed_fraction",
        "vote_cancelled")  # fmt: skip
BAD_VALUES = np.array([np.nan, np.inf, -np.inf, -1.0, -1e-6, 3e38], np.float32)


def corrupt(y: np.ndarray, groups: list[slice], rng: np.random.Generator) -> np.ndarray:
    """A copy of healthy (T, S) readings with sensor faults, muscle-wide shifts and invalid readings."""
    y = y.copy()
    t_len, s_len = y.shape
    for _ in range(25):  # single-sensor faults of 5 to 100 steps
        s, t0 = rng.integers(s_len), rng.integers(t_len - 100)
        t1, kind, spread = t0 + rng.integers(5, 100), rng.integers(5), y[:, s].std()
        if kind == 0:
            y[t0:t1, s] += rng.normal(0, 3) * spread  # offset
        elif kind == 1:
            y[t0:t1, s] = 0.01  # lost
        elif kind == 2:
            y[t0:t1, s] += rng.normal(0, 1, t1 - t0) * spread  # noise burst
        elif kind == 3:
            y[t0:t1, s] = y[t0, s]  # stuck
        else:
            y[t0:t1, s] *= 1.5  # gain
    for _ in range(6):  # a whole muscle's sensors shifted together (back-offs)
        muscle, t0 = groups[rng.integers(len(groups))], rng.integers(t_len - 60)
        y[t0 : t0 + rng.integers(3, 40), muscle] *= rng.uniform(0.5, 1.6)
    for _ in range(4):  # most sensors at once
        t0, cols = rng.integers(t_len - 30), rng.choice(s_len, (5 * s_len) // 8, replace=False)
        y[t0 : t0 + 15, cols] *= 1.8
    bad = rng.random(y.shape) < 0.004
    y[bad] = rng.choice(BAD_VALUES, bad.sum())
    return y


def streams(data: Path, groups: list[slice], steps: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Three cached trials: the first healthy, the others corrupted."""
    files = sorted(data.glob("*_100s.npz"))[:3]
    if len(files) < 3:
        raise SystemExit(f"need 3 cached trials (*_100s.npz) in {data}; run softleg reproduce or pass --data")
    rng = np.random.default_rng(seed)
    out = []
    for j, f in enumerate(files):
        d = np.load(f)
        u, y = d["u"][:steps].astype(np.float32), d["readings"][:steps].astype(np.float32)
        out.append((u, y if j == 0 else corrupt(y, groups, rng)))
    return out


def dump(path: str, data: Path, steps: int, seed: int, model: str) -> None:
    """Run the estimator on the streams and save every output array to ``path``."""
    import torch

    import estimators
    from testbed.experiments.training import load_estimator

    print(f"estimators from {Path(estimators.__file__).parent}", file=sys.stderr)
    torch.set_num_threads(1)
    est = load_estimator(f"testbed/data/estimator_{model}.pt", model)
    data_streams, out = streams(data, est.layout.slices(), steps, seed), {}
    for j, (u, y) in enumerate(data_streams):
        est.reset()
        rec = {k: [] for k in KEYS}
        for t in range(len(u)):
            if j == 2 and t == len(u) // 2:
                est.reset()  # a reset mid-stream
            e = est.step(u[t], y[t])
            for k in KEYS:
                rec[k].append(np.asarray(getattr(e, k)))
        out.update({f"step{j}_{k}": np.stack(v) for k, v in rec.items()})
    batch, rec = est.batch(3), {k: [] for k in KEYS}
    for t in range(min(600, steps)):
        if t == 300:
            batch.reset([1])
        idx = np.array([2, 0]) if t % 7 == 3 else None  # some steps step a subset, in another order
        rows = np.arange(3) if idx is None else idx
        e = batch.step(
            np.stack([data_streams[i][0][t] for i in rows]), np.stack([data_streams[i][1][t] for i in rows]), idx
        )
        for k in KEYS:
            value = np.asarray(getattr(e, k))
            full = np.zeros((3,) + value.shape[1:], value.dtype)
            full[rows] = value
            rec[k].append(full)
    out.update({f"batch_{k}": np.stack(v) for k, v in rec.items()})
    e = est.estimate(*data_streams[1])
    out.update({f"estimate_{k}": np.asarray(getattr(e, k)) for k in KEYS})
    np.savez(path, **out)


def differences(a_path: str, b_path: str) -> list[str]:
    """Names (with dtypes and shapes) of the arrays that are not byte-identical."""
    a, b = np.load(a_path), np.load(b_path)
    out = [f"{k}: only in one" for k in sorted(set(a.files) ^ set(b.files))]
    for k in sorted(set(a.files) & set(b.files)):
        x, y = a[k], b[k]
        if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
            out.append(f"{k}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="main", help="commit whose estimators/ is the reference")
    parser.add_argument("--model", default="original")
    parser.add_argument("--data", default=None, help="cached trials (default runs/data/<model>)")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--dump", default=None, help=argparse.SUPPRESS)  # internal: one side's run
    args = parser.parse_args()
    data = Path(args.data or f"runs/data/{args.model}")
    if args.dump:
        dump(args.dump, data, args.steps, args.seed, args.model)
        return
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "archive", args.base, "estimators"], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        own = [sys.executable, __file__, "--model", args.model, "--data", str(data), "--steps", str(args.steps),
               "--seed", str(args.seed), "--dump"]  # fmt: skip
        root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([tmp, root]))
        subprocess.run([*own, f"{tmp}/base.npz"], check=True, env=env)
        subprocess.run([*own, f"{tmp}/head.npz"], check=True, env=dict(os.environ, PYTHONPATH=root))
        diff = differences(f"{tmp}/base.npz", f"{tmp}/head.npz")
    n = 5 * len(KEYS)  # three single streams, the batch, estimate
    if diff:
        print(f"{len(diff)} of {n} output arrays differ from {args.base}:", *diff, sep="\n  ")
        sys.exit(1)
    print(f"all {n} output arrays bit-identical to {args.base} ({args.steps} steps per stream)")


if __name__ == "__main__":
    main()
