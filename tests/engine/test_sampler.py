"""The resumable, rank-sharded sampler."""

from sgn.engine.distributed import ShardedSampler


def test_shards_cover_the_dataset_and_orders_depend_on_seed_and_epoch():
    a = ShardedSampler(10, 0, 2, seed=3)
    b = ShardedSampler(10, 1, 2, seed=3)
    a.set_epoch(0)
    b.set_epoch(0)
    assert sorted(list(a) + list(b)) == list(range(10))
    first = list(a)
    a.set_epoch(1)
    assert list(a) != first
    a.set_epoch(0)
    assert list(a) == first


def test_start_skips_the_indices_already_seen():
    s = ShardedSampler(9, seed=0)
    s.set_epoch(2)
    full = list(s)
    s.set_epoch(2, start=4)
    assert list(s) == full[4:] and len(s) == 5


def test_padding_for_training_and_none_for_evaluation():
    train = [ShardedSampler(5, r, 2, seed=0) for r in range(2)]
    assert [len(s) for s in train] == [3, 3]
    ev = [ShardedSampler(5, r, 2, shuffle=False, pad=False) for r in range(2)]
    assert [list(s) for s in ev] == [[0, 2, 4], [1, 3]]
    assert [len(s) for s in ev] == [3, 2]
