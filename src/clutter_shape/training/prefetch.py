"""Preparing the next batch while the network works on this one.

A CPU training step spends part of its time in Python and numpy (drawing and augmenting
examples) and part in torch, which releases the GIL. One background thread that prepares
batch i + 1 while the caller trains on batch i hides the first part behind the second.
The batches are made in order by that single thread, so a random generator that only
``make`` uses draws the same numbers in the same order as a plain loop: the trained
network is the same bit for bit (``tests/test_point_segmentation.py`` trains the refiner both
ways; ``tests/test_training_engine.py`` checks the order and the draws).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

Item = TypeVar("Item")
Made = TypeVar("Made")


def prefetched(make: Callable[[Item], Made], items: Iterable[Item]) -> Iterator[Made]:
    """``make(item)`` for each item, in order, the next one made in a background thread
    while the caller uses the current one. An exception in ``make`` is raised here, at
    the item that raised it."""
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="prefetch") as pool:
        pending = None
        for item in items:
            following = pool.submit(make, item)
            if pending is not None:
                yield pending.result()
            pending = following
        if pending is not None:
            yield pending.result()
