"""A dataset's arrays handed to worker processes through shared memory, not copied.

A spawned worker otherwise receives the arrays pickled: the tactile array of the published
grasps alone is 1800 x 21 x 28 x 50 float32 (212 MB), serialised by the parent and rebuilt in
every worker. :class:`SharedArrays` puts the two large arrays in ``multiprocessing``
shared-memory blocks once; a worker maps them (:meth:`SharedArrays.attach`), so
every process reads the one copy.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from multiprocessing import shared_memory

import numpy as np

from ..dataset.arrays import GraspArrays

#: the fields worth sharing: the rest are a few kilobytes of labels and flags
LARGE = ("kinesthetic", "tactile")


@dataclass
class SharedArrays:
    """What crosses to a worker: the small fields, and the names of the shared blocks."""

    small: GraspArrays  #: the arrays with the large fields emptied
    blocks: dict[str, tuple[str, tuple[int, ...], str]]  #: field -> (block, shape, dtype)

    @classmethod
    def create(cls, arrays: GraspArrays) -> tuple[SharedArrays, list]:
        """The descriptor and the blocks (the caller closes and unlinks them when done)."""
        made, blocks = [], {}
        try:
            for name in LARGE:
                a = np.ascontiguousarray(getattr(arrays, name))
                shm = shared_memory.SharedMemory(create=True, size=max(a.nbytes, 1))
                made.append(shm)
                np.ndarray(a.shape, a.dtype, buffer=shm.buf)[...] = a
                blocks[name] = (shm.name, a.shape, a.dtype.str)
        except BaseException:
            release(made)
            raise
        empty = {n: np.zeros((0,), np.float32) for n in LARGE}
        return cls(replace(arrays, **empty), blocks), made

    def attach(self) -> tuple[GraspArrays, list]:
        """The full arrays over the shared blocks, and the handles to keep open."""
        handles, fields = [], {}
        for name, (block, shape, dtype) in self.blocks.items():
            shm = shared_memory.SharedMemory(name=block)
            handles.append(shm)
            # left writeable: torch warns on every read of a read-only array, and nothing
            # in a repetition writes into its dataset (prefixes and subsets are copies)
            fields[name] = np.ndarray(shape, np.dtype(dtype), buffer=shm.buf)
        return replace(self.small, **fields), handles


def release(blocks: list) -> None:
    for shm in blocks:
        try:
            shm.close()
            shm.unlink()
        except (FileNotFoundError, OSError):
            pass
