"""Batches drawn from the shuffled union of several datasets, rank-aware and resumable.

The paper splits the source and target training images randomly into batches of four: every
epoch, :class:`MixedBatchSampler` permutes the indices of
``torch.utils.data.ConcatDataset(datasets)`` (see :func:`mixed_dataset`) and cuts the
permutation into batches.

Rules (one place):

* **Order.** ``weights=None``: one permutation of the union ``0 .. N-1`` per epoch, drawn from
  ``numpy.random.default_rng([seed, epoch])``.  With ``weights`` (one per dataset, any
  positive scale): each dataset ``d`` has its own permutation stream
  (``default_rng([seed, epoch, 1, d, cycle])``, a fresh permutation each time it runs out),
  and each of the epoch's ``N`` slots (``N`` = the union's size) draws its dataset from the
  categorical distribution ``weights / sum(weights)`` (``default_rng([seed, epoch, 2])``),
  then takes that dataset's next index.  Slots are cut into batches in order.
* **Batches.** Consecutive runs of ``batch_size`` slots; with ``drop_last`` the final partial
  batch is dropped, otherwise kept as the last batch.
* **Ranks.** Global batch ``b`` goes to rank ``b % world_size``.  With ``drop_last`` the
  number of global batches is first cut to a multiple of ``world_size`` so that every rank
  yields the same number of full batches (DDP needs equal step counts); a rank never gets a
  partial batch.  Interleaving the ranks' batches gives the single-rank order.
* **Epochs.** :meth:`MixedBatchSampler.set_epoch` picks the permutation (as
  ``DistributedSampler``); it also calls ``set_epoch`` on every dataset that has one, so that
  per-sample augmentation follows the epoch.
* **Resume.** :meth:`~MixedBatchSampler.state_dict` holds ``epoch``, ``seed`` and
  ``batches`` (batches of this rank already yielded in the epoch); after
  :meth:`~MixedBatchSampler.load_state_dict` the next iteration continues from there, and
  ``set_epoch`` with the same epoch keeps that position.  A ``DataLoader`` pulls batches
  ahead of the training loop (``prefetch_factor × workers``), so a trainer should pass the
  number it has consumed: ``state_dict(consumed=k)``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence, Sized
from typing import Any

import numpy as np
import torch.utils.data
from numpy.typing import NDArray

from dstdata.errors import UsageError

__all__ = ["MixedBatchSampler", "mixed_dataset"]


def mixed_dataset(
    datasets: Sequence[torch.utils.data.Dataset[Any]],
) -> torch.utils.data.ConcatDataset[Any]:
    """The ``ConcatDataset`` whose indices :class:`MixedBatchSampler` yields."""
    return torch.utils.data.ConcatDataset(list(datasets))


class MixedBatchSampler(torch.utils.data.Sampler[list[int]]):
    """Batches of ``ConcatDataset(datasets)`` indices; see the module docstring for the rules.

    ``datasets``: the datasets (or anything sized) in ``ConcatDataset`` order; ``weights``:
    one positive number per dataset, or ``None`` for the plain shuffled union.
    """

    def __init__(
        self,
        datasets: Sequence[Sized],
        batch_size: int = 4,
        *,
        weights: Sequence[float] | None = None,
        seed: int,
        rank: int = 0,
        world_size: int = 1,
        drop_last: bool = True,
    ) -> None:
        if not datasets:
            raise UsageError("MixedBatchSampler needs at least one dataset, got none")
        self.datasets = list(datasets)
        self.sizes = [len(d) for d in self.datasets]
        if any(n < 1 for n in self.sizes):
            raise UsageError(f"dataset sizes {self.sizes}: every dataset needs ≥ 1 sample")
        if batch_size < 1:
            raise UsageError(f"batch_size={batch_size}, expected ≥ 1")
        if world_size < 1 or not 0 <= rank < world_size:
            raise UsageError(
                f"rank={rank}, world_size={world_size}: expected 0 ≤ rank < world_size"
            )
        self.weights: list[float] | None = None
        if weights is not None:
            w = [float(x) for x in weights]
            if len(w) != len(self.sizes) or not all(np.isfinite(x) and x > 0 for x in w):
                raise UsageError(
                    f"weights {list(weights)}: expected {len(self.sizes)} positive numbers, "
                    "one per dataset"
                )
            self.weights = w
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.rank, self.world_size = int(rank), int(world_size)
        self.drop_last = bool(drop_last)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(np.int64)
        self._epoch = 0
        self._start = 0  # batches to skip at the next __iter__ (a resumed position)
        self._yielded = 0  # batches of this rank yielded so far in the epoch

    # -- order ------------------------------------------------------------------------
    @property
    def epoch(self) -> int:
        return self._epoch

    @property
    def total(self) -> int:
        """Size of the union (slots per epoch)."""
        return int(self.offsets[-1])

    def order(self, epoch: int) -> NDArray[np.int64]:
        """The epoch's global slot order: ``N`` union indices."""
        n = self.total
        if self.weights is None:
            return np.random.default_rng([self.seed, epoch]).permutation(n).astype(np.int64)
        p = np.asarray(self.weights) / sum(self.weights)
        picks = np.random.default_rng([self.seed, epoch, 2]).choice(len(p), size=n, p=p)
        out = np.empty(n, dtype=np.int64)
        for d, size in enumerate(self.sizes):
            slots = np.flatnonzero(picks == d)
            cycles = -(-len(slots) // size)
            stream = np.concatenate(
                [np.random.default_rng([self.seed, epoch, 1, d, c]).permutation(size)
                 for c in range(cycles)]
                or [np.empty(0, dtype=np.int64)]
            )
            out[slots] = self.offsets[d] + stream[: len(slots)]
        return out

    def global_batches(self, epoch: int) -> list[list[int]]:
        """Every rank's batches of ``epoch`` in global order (before the rank split)."""
        order = self.order(epoch).tolist()
        bs = self.batch_size
        n_full = len(order) // bs
        batches = [order[i * bs : (i + 1) * bs] for i in range(n_full)]
        if self.drop_last:
            return batches[: len(batches) - len(batches) % self.world_size]
        if len(order) % bs:
            batches.append(order[n_full * bs :])
        return batches

    def batches(self, epoch: int) -> list[list[int]]:
        """This rank's batches of ``epoch``: global batches ``rank, rank + world_size, …``."""
        return self.global_batches(epoch)[self.rank :: self.world_size]

    # -- Sampler ----------------------------------------------------------------------
    def __iter__(self) -> Iterator[list[int]]:
        batches = self.batches(self._epoch)
        start, self._start = self._start, 0
        self._yielded = start
        for b in batches[start:]:
            self._yielded += 1
            yield b

    def __len__(self) -> int:
        n_global = self.total // self.batch_size
        if self.drop_last:
            return n_global // self.world_size
        n_global += int(self.total % self.batch_size > 0)
        return len(range(self.rank, n_global, self.world_size))

    def set_epoch(self, epoch: int) -> None:
        """Use ``epoch``'s permutation from the next iteration on (and tell the datasets).
        The same epoch again keeps a position restored by :meth:`load_state_dict`."""
        epoch = int(epoch)
        if epoch != self._epoch:
            self._epoch, self._start, self._yielded = epoch, 0, 0
        for d in self.datasets:
            set_epoch = getattr(d, "set_epoch", None)
            if callable(set_epoch):
                set_epoch(epoch)

    # -- resume -----------------------------------------------------------------------
    def state_dict(self, consumed: int | None = None) -> dict[str, Any]:
        """``epoch``, ``seed``, ``batches`` (this rank's batches done in the epoch: ``consumed``
        if given, else those yielded so far) and the configuration they refer to."""
        return {
            "epoch": self._epoch,
            "seed": self.seed,
            "batches": self._yielded if consumed is None else int(consumed),
            "sizes": list(self.sizes),
            "batch_size": self.batch_size,
            "weights": self.weights,
            "rank": self.rank,
            "world_size": self.world_size,
            "drop_last": self.drop_last,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state``: same epoch, after its ``batches`` batches."""
        mine = self.state_dict()
        for key in ("sizes", "batch_size", "weights", "world_size", "drop_last"):
            if key in state and state[key] != mine[key]:
                raise UsageError(
                    f"sampler state has {key}={state[key]!r} but this sampler has "
                    f"{mine[key]!r}; resume with the same datasets and batch settings"
                )
        batches = int(state["batches"])
        if not 0 <= batches <= len(self):
            raise UsageError(f"sampler state batches={batches}, expected 0..{len(self)}")
        self.seed = int(state["seed"])
        self.set_epoch(int(state["epoch"]))
        self._start = self._yielded = batches
