"""The family as the env's simulator steps see it: the contested placement never removes the ego.

Preset ``contested`` enters a pair of conflicting vehicles at a scheduled step and removes the
traffic in their way (``scenarios.base.ScenarioFamily.place_contested``, and the intersection's
clearing of its box and approaches). In recorded scenes that happens in the warm-up; in the env
it happens a few seconds into the episode, and the ego, driving up to the conflict, was "in the
way": it dropped out of ``road.vehicles`` and stayed frozen (never stepped, never collided with)
for the rest of the episode. Through :class:`KeepOnRoad` the ego is put back where it was in the
list, and the placement's own room rule is applied the other way round: a placed vehicle that
would have removed the ego (the ego within its free road on its route, or within 4 m plus the
ego's length elsewhere) is removed instead, so the ego takes its part in the contested arrival
rather than having a vehicle dropped onto it. The rest of the placement is unchanged.
"""

from __future__ import annotations

import numpy as np


class KeepOnRoad:
    """``family`` for ``sim.simulate.step_road``, except that its ``place_contested`` keeps ``keep``.

    Args:
        family: the scenario family (every other attribute is the family's own).
        keep: the vehicle the placement must not remove (the env's ego, or its copy in a rollout).
    """

    def __init__(self, family, keep) -> None:
        self._family, self._keep = family, keep

    def __getattr__(self, name: str):
        return getattr(self._family, name)

    def place_contested(self, road, cfg, step: int) -> None:
        before = list(road.vehicles)
        self._family.place_contested(road, cfg, step)
        if restore_vehicle(road, before, self._keep):
            drop_placed_near(road, self._keep)


def restore_vehicle(road, before: list, keep) -> bool:
    """Put ``keep`` back into ``road.vehicles`` if it was in ``before`` and is gone; True if it was.

    It goes back among the vehicles of ``before`` that are still there, in its old order; the
    placement appends its new vehicles after them, so the list is what it would have been had the
    placement spared it.
    """
    if not any(v is keep for v in before) or any(v is keep for v in road.vehicles):
        return False
    still = {id(v) for v in road.vehicles}
    ahead = next(n for n, v in enumerate(before) if v is keep)
    road.vehicles.insert(sum(1 for v in before[:ahead] if id(v) in still), keep)
    return True


def drop_placed_near(road, keep) -> list[int]:
    """Remove the placed contested vehicles (``road.contested_ids``) that leave ``keep`` less room
    than the placement keeps free around them; returns their track ids.

    The rule of ``scenarios.base.ScenarioFamily.place_contested``: a vehicle on the placed one's
    route needs its free road (braking distance, 1.5 s headway and 10 m at its speed), any other
    vehicle 4 m plus its own length.
    """
    from scenarios.base import _free_road

    placed = set(getattr(road, "contested_ids", None) or ())

    def crowds(v) -> bool:
        on_its_way = keep.lane_index[:2] in {r[:2] for r in v.route or ()}
        room = _free_road(float(v.speed)) if on_its_way else 4.0 + keep.LENGTH
        return float(np.linalg.norm(keep.position - v.position)) < room

    drop = [v for v in road.vehicles if v is not keep and int(v.track_id) in placed and crowds(v)]
    road.vehicles = [v for v in road.vehicles if not any(v is d for d in drop)]
    return [int(v.track_id) for v in drop]
