"""The set-based distance tasks' priority order over the measured pairs (`tb_core.controller.pair_priority`)."""

from __future__ import annotations

import numpy as np
import pytest

from tb_core.collision.proximity import NO_OBSTACLE, Pair
from tb_core.controller.pair_priority import SWAP_MARGIN, in_priority_order, priority_order


def _pair(key: int, acted: float, frame_id: int = 0) -> Pair:
    point = np.array([0.0, 0.0, acted])
    return Pair(acted, acted, 1.0, frame_id, point, np.array([0.0, 0.0, 1.0]), point, np.zeros(3), 0, key)


def test_without_a_margin_the_order_is_nearest_first() -> None:
    """With no margin the previous ranks count for nothing: the pairs come nearest first, a tie in measure order."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        distances = rng.uniform(0.0, 0.1, 4).round(3)
        pairs = [_pair(key, d) for key, d in enumerate(distances)]
        previous = list(rng.permutation(4))
        order = priority_order(pairs, previous, margin=0.0)
        assert order == sorted(range(4), key=lambda s: (distances[s], s))


@pytest.mark.parametrize("nearer_by", [0.5 * SWAP_MARGIN, 0.99 * SWAP_MARGIN])
def test_a_pair_keeps_its_rank_over_one_nearer_by_less_than_the_margin(nearer_by: float) -> None:
    """A pair ranked first at the last step stays first while the other is nearer than it by less than the margin,
    and the order does not depend on the order the pairs were measured in."""
    top, other = _pair(7, 0.060), _pair(9, 0.060 - nearer_by)
    assert priority_order([other, top], [7, 9]) == [1, 0]
    assert priority_order([top, other], [7, 9]) == [0, 1]


def test_a_pair_nearer_by_more_than_the_margin_takes_the_top_rank() -> None:
    """Past the margin the nearer pair ranks first, and then keeps that rank by the same margin (a hysteresis)."""
    top, other = _pair(7, 0.060), _pair(9, 0.060 - 1.01 * SWAP_MARGIN)
    assert priority_order([other, top], [7, 9]) == [0, 1]
    # back within the margin of each other: the new order holds
    top, other = _pair(7, 0.0595), _pair(9, 0.060)
    assert priority_order([top, other], [9, 7]) == [1, 0]


def test_a_pair_new_among_them_ranks_below_unless_it_is_that_much_nearer() -> None:
    """A pair not acted on at the last step ranks below those that were, unless it is nearer than each by the
    margin per rank between them."""
    known, new = _pair(1, 0.070), _pair(2, 0.070 - 0.5 * SWAP_MARGIN)
    assert priority_order([new, known], [1]) == [1, 0]
    assert priority_order([_pair(2, 0.070 - 1.5 * SWAP_MARGIN), known], [1]) == [0, 1]


def test_the_stack_reads_the_top_pair_in_the_critical_slot_and_reports_the_nearest() -> None:
    """Reordered, the proximity's control point, repulsion and obstacle are the top-ranked pair's, while the
    distance reported and the witness points stay the nearest pair's; in nearest-first order it is the proximity
    itself."""
    nearest, other = _pair(1, 0.050, frame_id=3), _pair(2, 0.051, frame_id=5)
    proximity = NO_OBSTACLE._replace(
        critical=0,
        d_minimal=nearest.distance,
        frame_id=nearest.frame_id,
        offset_local=nearest.offset_local,
        normal=nearest.normal,
        witness=nearest.witness,
        witness_obstacle=nearest.witness_other,
        obstacle=0,
        pairs=(nearest, other),
    )
    assert in_priority_order(proximity, [0, 1]) is proximity
    stacked = in_priority_order(proximity, [1, 0])
    assert stacked.pairs == (other, nearest)
    assert stacked.frame_id == other.frame_id
    np.testing.assert_array_equal(stacked.offset_local, other.offset_local)
    assert stacked.d_minimal == nearest.distance
    np.testing.assert_array_equal(stacked.witness, nearest.witness)
