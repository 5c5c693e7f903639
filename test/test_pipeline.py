"""pipeline.prefetched: the frames of the offline path read ahead in a worker thread."""
import threading

import pytest

from bladevib_ros.pipeline import prefetched


def test_order_and_values_are_the_producers():
    assert list(prefetched(iter(range(1000)), depth=3)) == list(range(1000))


def test_a_producer_error_is_raised_in_the_consumer_after_the_items_before_it():
    def items():
        yield from range(5)
        raise ValueError("corrupt frame")

    got = []
    with pytest.raises(ValueError, match="corrupt frame"):
        for x in prefetched(items(), depth=2):
            got.append(x)
    assert got == [0, 1, 2, 3, 4]


def test_stopping_early_stops_the_producer():
    produced = []

    def items():
        for k in range(10_000):
            produced.append(k)
            yield k

    gen = prefetched(items(), depth=4)
    assert [next(gen) for _ in range(3)] == [0, 1, 2]
    gen.close()
    assert not any(t.name == "prefetch" and t.is_alive() for t in threading.enumerate())
    assert len(produced) <= 3 + 4 + 2  # consumed + queue + the one in flight
