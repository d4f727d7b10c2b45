"""The experiments' seed ranges, fixed once so that no experiment can tune on a test layout.

* *search* seeds (1000..): every choice an experiment makes, the fixed CBF's grid search
  and the learning curves (when a run first reaches a quality), is made on these;
* *test* seeds (0..): only report; nothing is chosen on them;
* *training* seeds (0, 1, 2): the PPO seeds of the learned rows. Training draws its
  layouts from its own PRNG stream, never from ``PRNGKey(test seed)``, so a training seed
  and a test seed of the same number do not share a layout.
"""

from __future__ import annotations

from collections.abc import Sequence

from jcbf.common.errors import InputError

SEARCH_FIRST_SEED = 1000
TEST_FIRST_SEED = 0
TRAIN_SEEDS = (0, 1, 2)


def split_seeds(count: int, search_first: int = SEARCH_FIRST_SEED,
                test_first: int = TEST_FIRST_SEED, num_test: int | None = None
                ) -> tuple[list[int], list[int]]:
    """(search seeds, test seeds): `count` search seeds from `search_first`, `num_test`
    (default `count`) test seeds from `test_first`; InputError naming ``test_seeds`` when
    the ranges overlap."""
    search = list(range(search_first, search_first + count))
    test = list(range(test_first, test_first + (count if num_test is None else num_test)))
    check_disjoint(search, test)
    return search, test


def check_disjoint(search: Sequence[int], test: Sequence[int]) -> None:
    """InputError naming ``test_seeds`` when a test seed is also a search seed."""
    overlap = sorted(set(int(s) for s in search) & set(int(s) for s in test))
    if overlap:
        raise InputError.for_field(
            "test_seeds", f"{min(test)}..{max(test)} overlap the search seeds "
            f"{min(search)}..{max(search)} (e.g. {overlap[0]}); move one of the ranges")
