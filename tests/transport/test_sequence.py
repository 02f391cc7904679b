"""Sequence tracking: gaps, duplicates, late (reordered) arrivals and sender restarts."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from transport.sequence import DUPLICATE, JUMP, LATE, NEW, RESTART, SeqTracker


def test_losses_before_the_first_arrival_count_from_seq_0():
    t = SeqTracker()
    assert t.accept(3) == NEW and t.missing == 3
    assert t.accept(1) == LATE and t.missing == 2
    late_joiner = SeqTracker(start=None)
    assert late_joiner.accept(3) == NEW and late_joiner.missing == 0


def test_classifies_each_arrival():
    t = SeqTracker(window=100)
    verdicts = [t.accept(s) for s in (0, 1, 2, 5, 3, 3, 6, 6, 4)]
    assert verdicts == [NEW, NEW, NEW, NEW, LATE, DUPLICATE, NEW, DUPLICATE, LATE]
    assert t.counts() == {"gaps": 2, "missing": 0, "reordered": 2, "duplicates": 2, "restarts": 0, "jumps": 0}


def test_a_sender_restart_is_not_a_flood_of_duplicates():
    t = SeqTracker(window=10)
    for s in range(50):
        t.accept(s)
    assert t.accept(0) == RESTART
    assert t.accept(1) == NEW and t.restarts == 1 and t.duplicates == 0


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(0, 200), min_size=1, max_size=300))
def test_counts_are_consistent(seqs):
    for start in (0, None):
        t = SeqTracker(window=1000, start=start)
        verdicts = [t.accept(s) for s in seqs]
        delivered = [s for s, v in zip(seqs, verdicts) if v != DUPLICATE]
        distinct = set(seqs)
        assert sorted(delivered) == sorted(distinct)
        assert t.duplicates == len(seqs) - len(distinct)
        first, top = (seqs[0] if start is None else 0), max(seqs)
        assert t.missing == (top - first + 1) - len({s for s in distinct if s >= first})
        assert t.reordered == verdicts.count(LATE)
        late_inside = [s for s, v in zip(seqs, verdicts) if v == LATE and s >= first]
        assert t.gaps == t.missing + len(late_inside)
        assert t.restarts == 0


def test_one_far_jump_does_not_make_the_genuine_stream_old():
    t = SeqTracker(window=100)
    for s in range(10):
        t.accept(s)
    assert t.accept(1_000_000) == JUMP  # a stray (or forged) seq far ahead
    verdicts = [t.accept(s) for s in range(10, 20)]
    assert verdicts == [NEW] * 10  # the genuine stream goes on as if nothing happened
    assert t.highest == 19 and t.gaps == 0 and t.missing == 0 and t.restarts == 0 and t.jumps == 1


def test_a_jump_the_stream_continues_from_is_a_restart_without_gaps():
    t = SeqTracker(window=100)
    for s in range(10):
        t.accept(s)
    assert t.accept(5000) == JUMP
    assert t.accept(5001) == RESTART
    assert t.accept(5002) == NEW
    assert t.highest == 5002 and t.gaps == 0 and t.restarts == 1
