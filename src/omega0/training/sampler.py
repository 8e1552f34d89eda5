"""A resumable, distributed, weighted sampler over a mixture of datasets.

It follows `torch.utils.data.DistributedSampler`'s semantics (one shuffled order per epoch,
padded to a multiple of the world size, rank r takes positions r, r + W, r + 2W, ...), adds
per-dataset mixture weights, and can start mid-epoch at any sample position, which is what
exact resume needs. The stream is infinite; the trainer stops after `steps` batches.

Epoch e of a mixture with sizes n_d and weights w_d: dataset d contributes
round(w_d / sum(w) * N) items (N = sum of sizes), drawn by cycling through fresh
permutations of its indices, and the union is shuffled. Without weights every item appears
exactly once per epoch. Everything derives from numpy Generators seeded by (seed, epoch).
"""

from __future__ import annotations

import numpy as np
from torch.utils.data import Sampler


class MixtureSampler(Sampler[int]):
    def __init__(
        self,
        sizes: list[int],
        weights: list[float] | tuple[float, ...] | None = None,
        *,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        if not sizes or any(n <= 0 for n in sizes):
            raise ValueError(f"every dataset in the mixture needs at least one item, got sizes {sizes}")
        if weights is not None and len(weights) and len(weights) != len(sizes):
            raise ValueError(f"{len(weights)} weights for {len(sizes)} datasets")
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} outside world size {world_size}")
        self.sizes = list(sizes)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)[:-1]]).astype(np.int64)
        self.weights = list(weights) if weights is not None and len(weights) else None
        self.seed, self.rank, self.world_size = seed, rank, world_size
        total = sum(self.sizes)
        if self.weights is None:
            self.counts = list(self.sizes)
        else:
            w = np.asarray(self.weights, dtype=np.float64)
            w = w / w.sum()
            self.counts = [int(round(x)) for x in w * total]
            if sum(self.counts) == 0:
                raise ValueError(f"weights {self.weights} give an empty epoch")
        self.epoch_len = sum(self.counts)
        self.per_rank = -(-self.epoch_len // world_size)  # ceil: padded like DistributedSampler
        self.start = 0  # first per-rank position to yield

    def set_position(self, per_rank_samples_seen: int) -> None:
        """Resume: the next yielded item is this rank's `per_rank_samples_seen`-th (from 0)."""
        self.start = int(per_rank_samples_seen)

    def epoch_order(self, epoch: int) -> np.ndarray:
        """The global order of epoch `epoch` (length epoch_len), as indices into the concatenation."""
        rng = np.random.default_rng([self.seed, epoch])
        parts = []
        for d, (n, c) in enumerate(zip(self.sizes, self.counts, strict=False)):
            reps = -(-c // n)
            idx = np.concatenate([rng.permutation(n) for _ in range(reps)])[:c] if c else np.zeros(0, np.int64)
            parts.append(idx.astype(np.int64) + self.offsets[d])
        order = np.concatenate(parts)
        return order[rng.permutation(len(order))]

    def rank_order(self, epoch: int) -> np.ndarray:
        order = self.epoch_order(epoch)
        pad = self.per_rank * self.world_size - len(order)
        if pad:
            order = np.concatenate([order, order[:pad]])
        return order[self.rank :: self.world_size]

    def __iter__(self):
        epoch, offset = divmod(self.start, self.per_rank)
        while True:
            order = self.rank_order(epoch)
            for i in order[offset:]:
                yield int(i)
            epoch, offset = epoch + 1, 0

    def __len__(self) -> int:  # one epoch for this rank (the iterator itself is endless)
        return self.per_rank
