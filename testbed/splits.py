"""The training, validation and test data of every leg, named in one place (issue 15).

Choose on validation, report on test: every default, threshold, gain, prior, early-stopping point and
architecture is picked by looking at the **training** or **validation** sets below; the **test** sets
are read only by the code that writes reports. Selection code paths (PID tuning, detector studies,
policy evaluation callbacks, estimator comparisons) pass the seeds they read through
:func:`check_selection`, which refuses a test seed; a test holds each path to it.

All sets are on the same physical leg (``leg_seed`` 0, the shipped estimators' leg): the same sensors,
other babbling.

Open-loop trials are the evaluation runs of :class:`testbed.datasets.DatasetConfig` with the set's
``data_seed`` (run ``k`` babbles with seed ``data_seed * 10_000 + 3_000 + k``) and faults drawn from
``fault_seed`` (trial ``k``'s faults from ``fault_seed * 1000 + k``,
:func:`testbed.experiments.evaluation.trial_fault_seed`).

Closed-loop episodes are env resets with the set's episode seeds (``env.reset(seed=s)``: target,
starting posture, sensor noise and which sensors fail all follow from ``s``).

History: up to session 2, choices (detector options, the consensus prior, ``replace="mu"``, the
configuration table of ``benchmarks/RESULTS.md``) were made on the data seed 0 evaluation trials, which
were also the reported trials, and on data seed 7. Both are validation now; the test sets below are
seeds no code had read before they were named here.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

SPLITS = ("train", "validation", "test")


@dataclass(frozen=True)
class TrialSet:
    """Open-loop babbling trials of one leg (see the module docstring).

    Attributes:
        name: Short name used in reports and cache folders.
        split: ``validation`` or ``test``.
        data_seed: ``DatasetConfig.seed`` of the trials.
        fault_seed: Base seed of the fault draws.
        trials: Number of trials.
        seconds: Length of each trial.
    """

    name: str
    split: str
    data_seed: int
    fault_seed: int
    trials: int
    seconds: float = 100.0

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"unknown split {self.split!r}; valid: {', '.join(SPLITS)}")

    def babbling_seeds(self) -> tuple[int, ...]:
        """The babbling seeds of the trials (``DatasetConfig`` evaluation runs)."""
        return tuple(self.data_seed * 10_000 + 3_000 + k for k in range(self.trials))

    def fault_seeds(self) -> tuple[int, ...]:
        """The seeds of each trial's fault draws."""
        return tuple(self.fault_seed * 1000 + k for k in range(self.trials))


@dataclass(frozen=True)
class EpisodeSet:
    """Closed-loop episode seeds (``env.reset(seed=s)``).

    Attributes:
        name: Short name used in reports.
        split: ``train``, ``validation`` or ``test``.
        seeds: The episode seeds, in the order experiments take them.
    """

    name: str
    split: str
    seeds: tuple[int, ...]

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"unknown split {self.split!r}; valid: {', '.join(SPLITS)}")
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))

    def first(self, n: int) -> tuple[int, ...]:
        """The first ``n`` seeds (a grid of ``n`` seeds); more than the set holds is an error."""
        if not 1 <= n <= len(self.seeds):
            raise ValueError(f"the {self.name} set has {len(self.seeds)} episode seeds, asked for {n}")
        return self.seeds[:n]


# ------------------------------------------------------------------------------------------ training
#: ``DatasetConfig.seed`` of every training set (proprioception, LSTM, fast babbling runs).
TRAIN_DATA_SEED = 0
#: Closed-loop episodes that may enter training data (closed-loop collection, DAgger rounds) and the
#: resets of RL training envs that are seeded explicitly.
TRAIN_EPISODES = EpisodeSet("train", "train", tuple(range(20_000, 30_000)))

# ---------------------------------------------------------------------------------------- validation
#: Every open-loop choice is made here (10 trials of data seed 7, faults from seed 7).
VALIDATION_TRIALS = TrialSet("validation", "validation", data_seed=7, fault_seed=7, trials=10)
#: The trials the reports scored up to session 2 (data seed 0, faults from seed 0); choices were made
#: on them, so they are validation now and never scored as a test again.
LEGACY_TRIALS = TrialSet("legacy", "validation", data_seed=0, fault_seed=0, trials=5)
#: Every closed-loop choice (PID gains, policy checkpoints, estimator variants in the loop): the PID
#: tuning seeds 1000-1003 and the loop diagnosis seeds 100-112 are among them.
VALIDATION_EPISODES = EpisodeSet("validation", "validation", (*range(100, 200), *range(1000, 2000)))

# ---------------------------------------------------------------------------------------------- test
#: The paper's protocol (5 trials x 100 s), for the side-by-side tables with the paper's numbers.
TEST_PAPER_TRIALS = TrialSet("test-paper", "test", data_seed=31, fault_seed=31, trials=5)
#: The larger held-out set the verdicts are read on (95 % intervals over trials).
TEST_TRIALS = TrialSet("test", "test", data_seed=32, fault_seed=32, trials=20)
#: The closed-loop grid's episodes (its first ``n`` seeds). The shipped grid reads the first 20; the wide
#: grid (``results/tracking_wide``) the first 80, to decide goals a 20-episode interval straddles. Seeds
#: 5020-5099 were added in session 12; no code had read them before.
TEST_EPISODES = EpisodeSet("test", "test", tuple(range(5000, 5100)))

TRIAL_SETS = {s.name: s for s in (VALIDATION_TRIALS, LEGACY_TRIALS, TEST_PAPER_TRIALS, TEST_TRIALS)}
EPISODE_SETS = {s.name: s for s in (TRAIN_EPISODES, VALIDATION_EPISODES, TEST_EPISODES)}


def trial_set(name: str) -> TrialSet:
    """A trial set by name (``validation``, ``legacy``, ``test-paper``, ``test``)."""
    try:
        return TRIAL_SETS[name]
    except KeyError:
        raise ValueError(f"unknown trial set {name!r}; valid: {', '.join(TRIAL_SETS)}") from None


def episode_set(name: str) -> EpisodeSet:
    """An episode set by name (``train``, ``validation``, ``test``)."""
    try:
        return EPISODE_SETS[name]
    except KeyError:
        raise ValueError(f"unknown episode set {name!r}; valid: {', '.join(EPISODE_SETS)}") from None


def _test_babbling_seeds() -> frozenset[int]:
    return frozenset(s for t in TRIAL_SETS.values() if t.split == "test" for s in t.babbling_seeds())


def _test_data_seeds() -> frozenset[int]:
    return frozenset(t.data_seed for t in TRIAL_SETS.values() if t.split == "test")


class TestSeedError(ValueError):
    """A selection code path was handed a seed of a test set."""


def check_selection(
    *,
    episodes: Iterable[int] = (),
    data_seeds: Iterable[int] = (),
    fault_seeds: Iterable[int] = (),
    babbling_seeds: Iterable[int] = (),
    what: str = "a selection",
) -> None:
    """Refuse any test seed in what a tuning or selection code path is about to read.

    Args:
        episodes: Closed-loop episode seeds.
        data_seeds: ``DatasetConfig.seed`` values of open-loop trials.
        fault_seeds: Base fault seeds of open-loop trials.
        babbling_seeds: Babbling seeds of single recordings.
        what: Names the caller in the error.

    Raises:
        TestSeedError: Naming the seed and the test set it belongs to.
    """
    test_eps = {s for e in EPISODE_SETS.values() if e.split == "test" for s in e.seeds}
    bad = sorted(set(int(s) for s in episodes) & test_eps)
    if bad:
        raise TestSeedError(f"{what} may not read test episode seeds {bad[:5]} (splits.TEST_EPISODES)")
    test_sets = [t for t in TRIAL_SETS.values() if t.split == "test"]
    for seed in data_seeds:
        if int(seed) in _test_data_seeds():
            raise TestSeedError(f"{what} may not read the test trials of data seed {seed} (splits.TEST_*_TRIALS)")
    for seed in fault_seeds:
        if any(int(seed) == t.fault_seed for t in test_sets):
            raise TestSeedError(f"{what} may not use the test sets' fault seed {seed}")
    bad = sorted(set(int(s) for s in babbling_seeds) & _test_babbling_seeds())
    if bad:
        raise TestSeedError(f"{what} may not read test babbling seeds {bad[:5]}")


def check_validation_episodes(seeds: Iterable[int], what: str = "a selection") -> None:
    """Refuse closed-loop episode seeds a choice may not read: any outside the validation set (and so any
    test seed, :func:`check_selection`).

    Raises:
        ValueError: Naming the first and last seed and the set they must come from.
        TestSeedError: For a test seed among them.
    """
    seeds = [int(s) for s in seeds]
    check_selection(episodes=seeds, what=what)
    outside = sorted(set(seeds) - set(VALIDATION_EPISODES.seeds))
    if outside:
        raise ValueError(
            f"{what}: episodes {outside[:5]} are not validation episodes (testbed.splits.VALIDATION_EPISODES)"
        )
