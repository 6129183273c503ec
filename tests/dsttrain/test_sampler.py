"""MixedBatchSampler: shuffled union, ranks, epochs, weights, exact mid-epoch resume."""

from __future__ import annotations

from itertools import islice

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dstdata.errors import UsageError
from dsttrain.data import MixedBatchSampler, mixed_dataset


class _Sized(torch.utils.data.Dataset[int]):
    def __init__(self, n: int) -> None:
        self.n = n
        self.epochs: list[int] = []

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> int:
        return i

    def set_epoch(self, e: int) -> None:
        self.epochs.append(e)


def _flat(batches: list[list[int]]) -> list[int]:
    return [i for b in batches for i in b]


def test_each_epoch_is_a_new_permutation_of_the_union() -> None:
    ds = [_Sized(7), _Sized(10)]
    s = MixedBatchSampler(ds, 4, seed=0)
    assert len(s) == 4
    e0 = list(s)
    assert all(len(b) == 4 for b in e0) and len(e0) == 4
    assert len(set(_flat(e0))) == 16 and set(_flat(e0)) <= set(range(17))
    assert list(s) == e0  # same epoch, same order
    s.set_epoch(1)
    e1 = list(s)
    assert e1 != e0 and len(set(_flat(e1))) == 16
    assert ds[0].epochs == [1] and ds[1].epochs == [1]  # the datasets follow the epoch
    # batches mix both datasets (indices ≥ 7 are the second one)
    assert any(min(b) < 7 <= max(b) for b in e0 + e1)


def test_drop_last_false_keeps_the_partial_batch() -> None:
    s = MixedBatchSampler([_Sized(7), _Sized(10)], 4, seed=0, drop_last=False)
    batches = list(s)
    assert len(s) == len(batches) == 5 and len(batches[-1]) == 1
    assert sorted(_flat(batches)) == list(range(17))


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.integers(1, 30), min_size=1, max_size=3), st.integers(1, 5),
    st.integers(1, 4), st.integers(0, 1000), st.booleans(),
)
def test_ranks_are_disjoint_and_interleave_to_the_single_rank_order(
    sizes: list[int], bs: int, world: int, seed: int, weighted: bool
) -> None:
    ds = [_Sized(n) for n in sizes]
    weights = [float(i + 1) for i in range(len(sizes))] if weighted else None
    single = list(MixedBatchSampler(ds, bs, weights=weights, seed=seed))
    ranks = [list(MixedBatchSampler(ds, bs, weights=weights, seed=seed, rank=r,
                                    world_size=world)) for r in range(world)]
    n = len(ranks[0])
    assert all(len(r) == n for r in ranks)  # equal step counts for DDP
    assert all(len(b) == bs for r in ranks for b in r)  # never a partial batch
    assert n == len(MixedBatchSampler(ds, bs, weights=weights, seed=seed, world_size=world))
    interleaved = [ranks[r][k] for k in range(n) for r in range(world)]
    assert interleaved == single[: n * world]
    assert len(single) - n * world < world  # at most world − 1 batches left over
    if not weighted:  # a permutation: slots are distinct, so ranks are disjoint
        sets = [set(_flat(r)) for r in ranks]
        assert sum(len(x) for x in sets) == len(set().union(*sets))


def test_resume_mid_epoch_twice_in_a_row() -> None:
    ds = [_Sized(30), _Sized(25)]

    def make() -> MixedBatchSampler:
        return MixedBatchSampler(ds, 4, seed=42, rank=1, world_size=2)

    ref = make()
    ref.set_epoch(3)
    expect = list(ref)
    a = make()
    a.set_epoch(3)
    first = list(islice(iter(a), 2))
    state = a.state_dict()
    assert (state["epoch"], state["seed"], state["batches"]) == (3, 42, 2)
    b = make()
    b.load_state_dict(state)
    b.set_epoch(3)  # a resume loop sets the same epoch again: the position is kept
    it = iter(b)
    second = list(islice(it, 3))
    state2 = b.state_dict()
    assert state2["batches"] == 5
    c = make()
    c.load_state_dict(state2)
    rest = list(c)
    assert first + second + rest == expect
    c.set_epoch(4)  # the next epoch starts from its beginning
    ref.set_epoch(4)
    assert list(c) == list(ref)


def test_state_counts_what_the_trainer_consumed() -> None:
    s = MixedBatchSampler([_Sized(40)], 4, seed=1)
    it = iter(s)
    list(islice(it, 6))  # a DataLoader pulled 6 ahead, the trainer used 4
    state = s.state_dict(consumed=4)
    r = MixedBatchSampler([_Sized(40)], 4, seed=1)
    r.load_state_dict(state)
    assert list(r) == list(MixedBatchSampler([_Sized(40)], 4, seed=1))[4:]


def test_weights_set_the_proportions_on_a_large_draw() -> None:
    ds = [_Sized(200), _Sized(5000)]
    s = MixedBatchSampler(ds, 4, weights=[3.0, 1.0], seed=9)
    flat = np.array(_flat(list(s)))
    assert len(flat) == 5200  # epoch length = the union's size
    share = np.mean(flat < 200)
    assert share == pytest.approx(0.75, abs=0.03)
    # the small dataset is cycled through fresh permutations: every index before any repeat
    small = flat[flat < 200]
    assert sorted(small[:200].tolist()) == list(range(200))
    big = flat[flat >= 200]
    assert len(set(big.tolist())) == len(big)  # not exhausted: no repeats


def test_state_from_another_configuration_is_refused() -> None:
    state = MixedBatchSampler([_Sized(10)], 4, seed=0).state_dict()
    with pytest.raises(UsageError, match="sizes"):
        MixedBatchSampler([_Sized(11)], 4, seed=0).load_state_dict(state)
    with pytest.raises(UsageError, match="batch_size"):
        MixedBatchSampler([_Sized(10)], 2, seed=0).load_state_dict(state)


def test_bad_arguments() -> None:
    with pytest.raises(UsageError, match="rank"):
        MixedBatchSampler([_Sized(3)], seed=0, rank=2, world_size=2)
    with pytest.raises(UsageError, match="weights"):
        MixedBatchSampler([_Sized(3), _Sized(4)], seed=0, weights=[1.0])
    with pytest.raises(UsageError, match="weights"):
        MixedBatchSampler([_Sized(3)], seed=0, weights=[0.0])


def test_drives_a_dataloader_over_the_concatenation() -> None:
    ds = [_Sized(6), _Sized(9)]
    s = MixedBatchSampler(ds, 4, seed=5)
    loader = torch.utils.data.DataLoader(mixed_dataset(ds), batch_sampler=s)
    got = [b.tolist() for b in loader]
    # ConcatDataset maps union index j ≥ 6 to the second dataset's j − 6
    assert got == [[j if j < 6 else j - 6 for j in b] for b in s]
    assert len(loader) == 3
