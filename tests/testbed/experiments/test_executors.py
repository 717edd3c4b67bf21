"""The evaluation grid through every executor: same numbers anywhere, resumable from its cache."""

import dataclasses
import json
import signal
import time

import pytest
import torch

from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments import evaluation
from testbed.experiments.evaluation import (
    evaluate,
    extra_scenarios,
    grid_tasks,
    paper_scenarios,
    run_grid,
)
from testbed.experiments.executors import Executor, ProcessExecutor, SerialExecutor, make_executor, run_cached
from testbed.experiments.tracking import shipped_estimator

DATASET = DatasetConfig("original", eval_trials=2, eval_seconds=10.0)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    data = tmp_path_factory.mktemp("data")
    trials = build_datasets(DATASET, data, workers=1, progress=False, purposes=("evaluation",)).evaluation
    paths = [data / run.filename(DATASET) for run in DATASET.runs() if run.purpose == "evaluation"]
    scenarios = [s for s in paper_scenarios() if s.name in ("normal", "offset", "consecutive")]
    scenarios += [s for s in extra_scenarios() if s.name == "intermittent"]  # draws per sample: seeding matters
    tasks = grid_tasks("original", "shipped:original", DATASET, paths, scenarios, fault_seed=3)
    return trials, scenarios, tasks


def _dump(results):
    return json.dumps([r.to_dict() for r in results])  # NaN-safe exact comparison


def test_grid_has_one_task_per_scenario_trial_and_detection_setting(grid):
    _, scenarios, tasks = grid
    assert len(tasks) == len(scenarios) * 2 * 2 == 16
    assert [(t.scenario.name, t.trial, t.fault_detection) for t in tasks[:4]] == [
        ("normal", 0, True),
        ("normal", 0, False),
        ("normal", 1, True),
        ("normal", 1, False),
    ]


def test_every_backend_and_worker_count_gives_identical_results(grid):
    trials, scenarios, tasks = grid
    serial, ran = run_grid(tasks, SerialExecutor(), progress=False)
    assert ran == len(tasks)
    with ProcessExecutor(2) as pool:
        pooled, _ = run_grid(tasks, pool, progress=False)
    assert _dump(pooled) == _dump(serial)
    # The classic in-memory evaluate() on the same seeds (one torch thread, as every task runs).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        classic = evaluate(shipped_estimator("original"), trials, scenarios, fault_seed=3)
    finally:
        torch.set_num_threads(threads)
    for r in classic:
        r.model = "original"
    assert _dump(classic) == _dump(serial)
    # and a different fault seed really changes the faulty readings
    other, _ = run_grid(
        [dataclasses.replace(t, fault_seed=4) for t in tasks if t.scenario.name == "offset"], progress=False
    )
    assert _dump(other) != _dump([r for r in serial if r.scenario == "offset"])


def test_ray_backend_on_a_local_instance_matches(grid):
    pytest.importorskip("ray")
    _, _, tasks = grid
    serial, _ = run_grid(tasks, SerialExecutor(), progress=False)
    with make_executor("ray", workers=2) as ray_executor:
        assert ray_executor.workers == 2
        remote, ran = run_grid(tasks, ray_executor, progress=False)
    assert ran == len(tasks) and _dump(remote) == _dump(serial)


class _CrashAfter(Executor):
    """Runs tasks in this process and dies (as a kill would) after ``n`` results."""

    def __init__(self, n):
        self.n, self.calls = n, 0

    def imap(self, fn, tasks):
        for i, task in enumerate(tasks):
            if i == self.n:
                raise KeyboardInterrupt
            self.calls += 1
            yield i, fn(task)


def test_interrupted_grid_resumes_from_its_cache(grid, tmp_path, monkeypatch):
    _, _, tasks = grid
    cache = tmp_path / "tasks"
    with pytest.raises(KeyboardInterrupt):
        run_grid(tasks, _CrashAfter(5), cache, progress=False)
    assert len(list(cache.glob("*.json"))) == 5 and not list(cache.glob("*.tmp"))
    resumed, ran = run_grid(tasks, SerialExecutor(), cache, progress=False)
    assert ran == len(tasks) - 5
    again, ran = run_grid(tasks, _CrashAfter(0), cache, progress=False)  # nothing left to run
    assert ran == 0 and _dump(again) == _dump(resumed)
    fresh, _ = run_grid(tasks, SerialExecutor(), progress=False)
    assert _dump(resumed) == _dump(fresh)
    # a damaged cache file is run again, and only that one
    victim = sorted(cache.glob("*.json"))[0]
    victim.write_text('{"truncated": ')
    _, ran = run_grid(tasks, SerialExecutor(), cache, progress=False)
    assert ran == 1
    # another fault seed is another result: nothing is reused
    other = [dataclasses.replace(t, fault_seed=9) for t in tasks[:2]]
    _, ran = run_grid(other, SerialExecutor(), cache, progress=False)
    assert ran == 2
    # and so is a changed detector or fault model (the code's digest is in every key)
    monkeypatch.setattr(evaluation, "code_digest", lambda: "changed-source")
    _, ran = run_grid(tasks[:3], SerialExecutor(), cache, progress=False)
    assert ran == 3


def test_pool_workers_leave_ctrl_c_to_the_parent():
    with ProcessExecutor(1) as ex:
        [(index, handler)] = list(ex.imap(signal.getsignal, [signal.SIGINT]))
    assert index == 0 and handler == signal.SIG_IGN


def test_a_grid_stopped_early_stops_its_running_task_instead_of_waiting_for_it():
    ex = ProcessExecutor(2)
    start = time.monotonic()
    workers = []
    with pytest.raises(KeyboardInterrupt):
        for index, _ in ex.imap(time.sleep, [0.0, 300.0]):
            assert index == 0
            workers = list(ex._pool._processes.values())
            raise KeyboardInterrupt  # what Ctrl-C does in the parent while the 300 s task runs
    ex.close()
    assert time.monotonic() - start < 120  # stopped, not waited for
    assert len(workers) == 2 and not any(p.is_alive() for p in workers)
    assert ex._pool is None
    with ex:  # a later grid gets a fresh pool
        assert list(ex.imap(abs, [-3])) == [(0, 3)]


def test_run_cached_refuses_shared_cache_files(tmp_path):
    with pytest.raises(ValueError, match="share one cache file"):
        run_cached(str, [1, 2], SerialExecutor(), [tmp_path / "a.json"] * 2)


def test_make_executor_names_the_valid_backends():
    with pytest.raises(ValueError, match="unknown backend 'dask'; valid backends: local, ray"):
        make_executor("dask")
    with pytest.raises(ValueError, match="workers must be at least 1"):
        make_executor("local", workers=0)
    assert isinstance(make_executor("local", workers=1), SerialExecutor)
    assert make_executor("local", workers=2).workers == 2


def test_a_worker_without_the_cached_trial_simulates_the_same_one(grid, tmp_path):
    from testbed.experiments.evaluation import run_task

    _, _, tasks = grid
    task = next(t for t in tasks if t.scenario.name == "offset" and t.trial == 1)
    elsewhere = dataclasses.replace(task, trial_path=str(tmp_path / "not-on-this-node.npz"))
    assert json.dumps(run_task(elsewhere)) == json.dumps(run_task(task))
