"""Where in a region to put an object that shares it with others: a free spot, not the region's centre.

LIBERO's `On(obj, region)` holds when the object's body origin lies inside the region's box (compared in the
region's frame) and the object touches the region's fixture. The expert aims at the region's centre, which is right
while the region is empty; "put both moka pots on the stove" puts two objects in one region, and the second one aimed
at the centre lands on the first. Here the object's footprint (its oriented box, moved with its body origin) is tried
at a grid of spots inside the region, `EDGE` in from its bounds, against the footprints of what already stands in it;
for an object with others still to come (the goal puts them in the same region), a spot must also leave each of
them a spot of its own. Among the spots that keep `GAP` to what stands there, the one that leaves the later objects
the most room (up to `ENOUGH`) wins, then the one nearest the centre. With nothing in the region and nothing to come
the spot is the centre, as before.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from harness.plugins.scripted.obb import OBBs, separation
from harness.plugins.scripted.scene import Region, Scene

GAP = 0.02  # footprint to footprint, at the spot aimed at: the hand lands within ~1 cm of it
ENOUGH = 0.035  # more room than this left for a later object buys nothing
EDGE = 0.02  # spots stay this far inside the region's bounds, so the origin still lands inside
STEP = 0.005


def inside(region: Region, point: np.ndarray) -> bool:
    """LIBERO's own test (`SiteObject.under`, xy part): the region's matrix applied to the offset, against its half
    sizes."""
    if region.half is None:
        return False
    delta = region.mat @ (np.asarray(point, dtype=np.float64) - region.pos)
    return bool(np.all(np.abs(delta[:2]) < region.half[:2]))


def _spots(region: Region) -> np.ndarray:
    """Candidate origins (N x 2, world xy), nearest the centre first; offsets `d` in the region's frame become
    `mat.T @ d` in the world, so that LIBERO's `mat @ offset` gives back `d`."""
    if region.half is None or np.any(region.half[:2] <= EDGE):
        return region.pos[None, :2].copy()
    nx, ny = np.floor((region.half[:2] - EDGE) / STEP + 1e-6)  # 0.055 / 0.005 is 10.999... in floating point
    xs = np.arange(-nx, nx + 1) * STEP
    ys = np.arange(-ny, ny + 1) * STEP
    d = np.array([[x, y, 0.0] for x in xs for y in ys])
    d = d[np.lexsort((d[:, 1], d[:, 0], np.linalg.norm(d, axis=1)))]
    return (region.pos + d @ region.mat)[:, :2]


def _flat(box: OBBs) -> OBBs:
    """The boxes moved to height zero: footprints compared in the plane (each keeps its own height)."""
    centre = box.center.copy()
    centre[:, 2] = 0.0
    return OBBs(centre, box.rot, box.half, box.owner)


def _footprints(scene: Scene, name: str, spots: np.ndarray) -> OBBs:
    """Object `name`'s flattened box with its body origin moved to each spot."""
    box = _flat(scene._object_obb(name))
    shift = box.center[0, :2] - scene.body_pos(name)[:2]
    n = len(spots)
    centre = np.zeros((n, 3))
    centre[:, :2] = spots + shift
    return OBBs(centre, np.repeat(box.rot, n, axis=0), np.repeat(box.half, n, axis=0), (name,) * n)


def _gap(boxes: OBBs, i: int, others: OBBs) -> float:
    if len(others) == 0:
        return np.inf
    return float(separation(boxes.center[i], boxes.rot[i], boxes.half[i], others).min())


def free_spot(scene: Scene, name: str, region_name: str, sharing: Sequence[str] = ()) -> np.ndarray:
    """World xy to aim object `name`'s origin at in region `region_name`; `sharing` names the objects the goal also
    puts there."""
    region = scene.region(region_name)
    movable = [o for o in scene.object_names() if o != name and not scene.is_fixture(o)]
    standing = [o for o in movable if inside(region, scene.body_pos(o))]
    later = [o for o in sharing if o != name and o not in standing and scene.has_object(o)]
    if not standing and not later:
        return region.pos[:2].copy()
    spots = _spots(region)
    mine = _footprints(scene, name, spots)
    placed = OBBs.concat([_flat(scene._object_obb(o)) for o in standing])
    theirs = [_footprints(scene, o, spots) for o in later]
    theirs_free = [np.array([_gap(other, j, placed) for j in range(len(other))]) for other in theirs]
    best: tuple[float, int] | None = None
    fallback: tuple[float, int] | None = None
    for i in range(len(spots)):
        gap = _gap(mine, i, placed)
        if fallback is None or gap > fallback[0] + 1e-9:
            fallback = (gap, i)
        if gap < GAP:
            continue
        # Room each later object still has at its best spot, next to this one and to what stands there.
        left = ENOUGH
        for other, free in zip(theirs, theirs_free):
            room = np.minimum(separation(mine.center[i], mine.rot[i], mine.half[i], other), free)
            left = min(left, float(room.max()))
        if best is None or left > best[0] + 1e-9:
            best = (left, i)
    chosen = best if best is not None else fallback
    assert chosen is not None
    return spots[chosen[1]].copy()
