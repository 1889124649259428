"""A vectorised sum-tree: batched priority updates and batched proportional sampling in ``O(B log N)`` numpy work."""

import math

import numpy as np

#: Up to this many leaves, :meth:`SumTree.update` walks each path in plain Python (faster than NumPy's per-call cost).
_SCALAR_UPDATE_MAX = 8


class SumTree:
    """
    Binary tree over ``capacity`` non-negative leaf values in which each inner node holds the sum of its children.
    Updates and searches take whole batches of indices and walk the ``log2(capacity)`` levels once, vectorised over
    the batch (no per-sample Python loop). Sums are recomputed from the children at each update, so they do not
    drift as incremental deltas would.

    :param capacity: Number of leaves.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"SumTree capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._depth = int(np.ceil(np.log2(self.capacity))) if self.capacity > 1 else 0
        self._leaves = 1 << self._depth  # a power of two >= capacity
        # Node 1 is the root, node i has children 2i and 2i + 1, leaf j is node leaves + j (node 0 unused).
        self._tree = np.zeros(2 * self._leaves, dtype=np.float64)

    @property
    def total(self) -> float:
        """Sum of all leaf values."""
        return float(self._tree[1])

    def __getitem__(self, indices: np.ndarray | int) -> np.ndarray:
        """Leaf values at ``indices``."""
        return self._tree[self._leaves + np.asarray(indices, dtype=np.int64)]

    def update(self, indices: np.ndarray, values: np.ndarray) -> None:
        """
        Set the leaves ``indices`` to ``values`` (for a repeated index the last value wins) and refresh the sums.

        :param indices: Leaf indices in ``[0, capacity)``.
        :param values: Non-negative finite values, broadcastable to ``indices``.
        """
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        values = np.broadcast_to(np.asarray(values, dtype=np.float64), indices.shape)
        if indices.size == 0:
            return
        few = indices.size <= _SCALAR_UPDATE_MAX  # checked and written in plain Python (faster for a few)
        if few:
            leaves, sums = indices.tolist(), values.tolist()
            in_range = all(0 <= index < self.capacity for index in leaves)
            valid = all(math.isfinite(value) and value >= 0 for value in sums)
        else:
            in_range = indices.min() >= 0 and indices.max() < self.capacity
            valid = bool(np.all(np.isfinite(values))) and values.min() >= 0
        if not in_range:
            raise IndexError(f"SumTree leaf index out of range [0, {self.capacity}): {indices}")
        if not valid:
            raise ValueError(f"SumTree values must be finite and >= 0, got {values}")
        if few:
            self._update_few(leaves, sums)
            return
        nodes = self._leaves + indices
        self._tree[nodes] = values
        tree = self._tree
        for _ in range(self._depth):  # one vectorised pass per level, leaves to root
            nodes = nodes >> 1  # a parent listed twice is written twice with the same sum: harmless
            tree[nodes] = tree[2 * nodes] + tree[2 * nodes + 1]

    def _update_few(self, indices: list[int], values: list[float]) -> None:
        """
        :meth:`update`'s writes for a few leaves, already checked (the acting step writes two per env), in plain
        Python: each sum the same float64 addition of the same two children, so the tree is bit for bit the vectorised
        update's, without its dozens of NumPy calls per level.
        """
        tree = self._tree
        for index, value in zip(indices, values, strict=True):
            tree[self._leaves + index] = value
        for index in indices:  # after every leaf is set, so that a path shared by two leaves ends with both
            node = self._leaves + index
            for _ in range(self._depth):
                node >>= 1
                tree[node] = tree[2 * node] + tree[2 * node + 1]

    def find(self, mass: np.ndarray) -> np.ndarray:
        """
        For each ``mass`` in ``[0, total)``, the leaf ``j`` with ``sum(leaves[:j]) <= mass < sum(leaves[:j + 1])``:
        a leaf is found with probability proportional to its value when ``mass`` is uniform. Leaves of value 0 are
        never returned.

        :param mass: Prefix-sum targets, any shape.
        :return: Leaf indices, the shape of ``mass``.
        """
        mass = np.array(mass, dtype=np.float64, copy=True)
        nodes = np.ones(mass.shape, dtype=np.int64)
        for _ in range(self._depth):  # one vectorised step per level, root to leaves
            left = self._tree[2 * nodes]
            # Go right when the mass is past the left subtree, but never into an empty subtree (rounding).
            right = (mass >= left) & (self._tree[2 * nodes + 1] > 0)
            mass = np.where(right, mass - left, mass)
            nodes = 2 * nodes + right
        return np.minimum(nodes - self._leaves, self.capacity - 1)

    def sample(self, batch_size: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """
        Stratified proportional sampling: one leaf from each of ``batch_size`` equal slices of the total mass.

        :param batch_size: Number of leaves.
        :param rng: Random generator (default: NumPy's global one, which SB3 seeds).
        :return: Leaf indices ``[batch_size]``.
        """
        if batch_size == 0:  # a batch of episode-start windows only draws none by priority
            return np.zeros(0, dtype=np.int64)
        total = self.total
        if not total > 0:
            raise ValueError("Cannot sample from a SumTree whose leaves are all zero")
        uniform = rng.random(batch_size) if rng is not None else np.random.random_sample(batch_size)
        mass = (np.arange(batch_size) + uniform) * (total / batch_size)
        return self.find(np.minimum(mass, np.nextafter(total, 0)))
