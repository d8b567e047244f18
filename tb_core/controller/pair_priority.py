"""The set-based distance tasks' priority order: which measured pair each task acts on, from one step to the next.

With `distances` k > 1 the set-based controller stacks one distance task per pair, the higher above the lower
(set-based paper, section III-B: the set-based tasks in priority order). Ranked afresh by distance each step, two
pairs about equally near (a sphere pressed between the Panda's upper arm and forearm) swap ranks every few steps;
where their rows conflict, the one on top is held and the other gives way, so each swap reverses the joints'
acceleration and the acceleration limit spends itself undoing the last one. A pair therefore keeps its rank over a
pair nearer than it by less than `SWAP_MARGIN` (a hysteresis on the ranking, as the tasks' own modes have one on
their sets), and a pair new among the k ranks below those it joins unless it is that much nearer.

The order only decides which pair each task acts on: the proximity's critical pair (the state's `d_minimal` and
witness points, the page's red or orange segment) stays the nearest, and its `pairs` stay nearest first.
"""

from __future__ import annotations

from collections.abc import Sequence

from tb_core.collision.proximity import Pair, Proximity

# m: how much nearer a lower-ranked pair must be to rank above another; above the distances' jitter from step to step
# (0.3-0.5 mm in the Panda's case), and no more, for a pair kept below one farther is the one that gives way
SWAP_MARGIN = 0.001


def priority_order(pairs: Sequence[Pair], previous_keys: Sequence[int], margin: float = SWAP_MARGIN) -> list[int]:
    """Indices of `pairs` in priority order: by acted distance, each pair's counted `margin` farther per rank it
    held below the top at the last step (`previous_keys`, top first; a pair not among them below the last)."""
    rank = {key: r for r, key in enumerate(previous_keys)}
    below = len(previous_keys)
    return sorted(range(len(pairs)), key=lambda s: (pairs[s].acted + margin * rank.get(pairs[s].key, below), s))


def in_priority_order(proximity: Proximity, order: Sequence[int]) -> Proximity:
    """The proximity as the stack reads it: its pairs in `order`, the top one's control point and repulsion in the
    critical slot's fields (the distance reported, `d_minimal`, stays the nearest pair's)."""
    if list(order) == list(range(len(proximity.pairs))):
        return proximity
    pairs = tuple(proximity.pairs[s] for s in order)
    top = pairs[0]
    return proximity._replace(
        frame_id=top.frame_id,
        offset_local=top.offset_local,
        normal=None if proximity.normal is None else top.normal,
        obstacle=top.obstacle,
        pairs=pairs,
    )
