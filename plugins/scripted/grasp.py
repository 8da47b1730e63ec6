"""Where to grasp an object, from its collision geometry and what stands around it.

Two grasps cover LIBERO's pick-and-place objects:
- *body*: the object fits between the open fingers (~7.4 cm usable) along some horizontal direction: grasp its
  middle from above, fingers across a narrow horizontal width;
- *rim*: it does not (bowls, 10.7 cm): pinch its wall, one finger inside and one outside;
- *knob*: it does not, but a small part stands up from the middle of its top (a moka pot's lid knob): pinch that
  from above, the open fingers straddling it over the lid. A solid pot has no rim to pinch (a pinch next to its
  handle bar misses), and it hangs level from a knob on its axis.

Among the candidate directions, the one whose hand (fingers, palm, wrist, swept down from the pre-grasp height)
keeps the most room to the other objects and fixtures wins; less wrist rotation breaks near-ties. Yaws are chosen
near the home yaw (0), so a plan depends on the scene only, and the previous plan is preferred among equals so it
does not flip between them from one query to the next.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.plugins.scripted.control import wrap, yaw_for_finger_axis
from harness.plugins.scripted.hand import OPEN_WIDTH, clearance, near
from harness.plugins.scripted.obb import OBBs, separation
from harness.plugins.scripted.scene import Scene

FINGER_GAP = 0.074  # usable opening between the pads (measured 0.076 fully open)
GRASP_DEPTH = 0.03  # how far below an object's top the grip site goes (the palm sits ~3 cm above it)
RIM_DEPTHS = (0.022, 0.017, 0.013)  # grip site below the rim; shallower when the palm would hit what is above
WALL = 0.006  # bowl wall: the grip site aims this far inside the outer radius
MIN_ABOVE_SUPPORT = 0.011  # the fingertips reach 1 cm below the grip site
ENOUGH_ROOM = 0.02  # more clearance than this buys nothing; then less rotation wins
PREGRASP = 0.06
KNOB_RISE = 0.012  # a lid knob stands at least this far above every other part of its object
KNOB_SIZE = 0.03  # and is at most this wide, so the open fingers straddle it with room to spare
KNOB_OFF_AXIS = 0.02  # and stands this close to the middle of the object's footprint, so it hangs level from it
# Grip site below the knob's top, the deepest that fits first. A moka pot's knob stands 1.9 cm above its lid, and the
# fingertips reach 1 cm below the grip site: the pinch goes 6-7 mm deep, and the pads hold the rest of the knob.
KNOB_DEPTHS = np.arange(GRASP_DEPTH, 0.0045, -0.001)
COMFORT_REACH = 0.70  # horizontal grip-site distance from the robot base the arm reaches with the hand down
ANGLES = np.deg2rad(np.arange(0.0, 180.0, 7.5))


@dataclass(frozen=True)
class Grasp:
    pos: np.ndarray  # grip-site position at grasp
    yaw: float
    kind: str  # "body" | "rim" | "knob"
    finger_axis: float  # angle of the finger axis in the xy plane
    room: float  # clearance of the hand at this grasp (metres; negative = it touches something)
    width: float = OPEN_WIDTH  # finger opening to approach with
    shallow: bool = False  # a rim pinched near its edge: holds, but carry it gently


def horizontal_widths(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Width of the point cloud along each direction in `ANGLES`, and the centre of each projection."""
    dirs = np.stack([np.cos(ANGLES), np.sin(ANGLES)], axis=1)
    proj = points[:, :2] @ dirs.T
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    return hi - lo, 0.5 * (hi + lo)


def _score(room: float, yaw: float, axis: float, prefer: Grasp | None, kind: str) -> float:
    s = min(room, ENOUGH_ROOM) - 0.01 * abs(yaw)
    if room < 0.0:  # the hand model touches something: only if nothing else fits
        s -= 0.05 - 2.0 * room
    if prefer is not None and prefer.kind == kind and abs(wrap(axis - prefer.finger_axis)) < 0.2:
        s += 0.004
    return s


def plan_grasp(
    scene: Scene,
    name: str,
    prefer: Grasp | None = None,
    floor: float | None = None,
    place_xy: np.ndarray | None = None,
) -> Grasp:
    """A grasp of object `name` from its current geometry; `floor` is the height the fingertips must stay above;
    `place_xy` (where the object's centre will go) steers an off-centre grasp to the side the arm can still reach
    once the object is there."""
    pts = scene.points(name)
    top, bottom = float(pts[:, 2].max()), float(pts[:, 2].min())
    floor = bottom if floor is None else floor
    centre = pts.mean(axis=0)
    others = near(scene.obstacles(exclude=(name,)), centre, 0.25)
    widths, centres = horizontal_widths(pts)
    if widths.min() <= FINGER_GAP:
        return _body_grasp(pts, top, bottom, floor, widths, centres, others, prefer)
    knob = _knob_grasp(scene, name, others, prefer)
    if knob is not None:
        return knob
    reach = None
    if place_xy is not None:
        reach = (np.asarray(place_xy, dtype=np.float64), scene.robot_base()[:2])
    return _rim_grasp(pts, top, floor, others, prefer, reach)


def _middle_across(pts: np.ndarray, j: int, centres: np.ndarray) -> tuple[float, np.ndarray]:
    """Finger axis `ANGLES[j]` and the xy middle of the points' extent along it and across it."""
    ang = float(ANGLES[j])
    u = np.array([math.cos(ang), math.sin(ang)])
    perp = np.array([-u[1], u[0]])
    along = pts[:, :2] @ perp
    return ang, u * centres[j] + perp * 0.5 * (along.min() + along.max())


def _body_grasp(
    pts: np.ndarray,
    top: float,
    bottom: float,
    floor: float,
    widths: np.ndarray,
    centres: np.ndarray,
    others: OBBs,
    prefer: Grasp | None,
) -> Grasp:
    z = max(bottom + 0.5 * min(top - bottom, 0.02), top - GRASP_DEPTH, floor + MIN_ABOVE_SUPPORT)
    best: tuple[float, Grasp] | None = None
    for j in np.flatnonzero(widths <= FINGER_GAP):
        ang, xy = _middle_across(pts, int(j), centres)
        pos = np.array([xy[0], xy[1], z])
        yaw = yaw_for_finger_axis(ang, 0.0)
        room = clearance(pos, yaw, others, sweep_up=PREGRASP)
        # Narrow grips hold better; a few millimetres of width are worth less than room for the fingers.
        score = _score(room, yaw, ang, prefer, "body") - 0.5 * float(widths[j])
        if best is None or score > best[0]:
            best = (score, Grasp(pos, yaw, "body", ang, room))
    assert best is not None
    return best[1]


def _lid_knob(scene: Scene, name: str) -> tuple[np.ndarray, OBBs] | None:
    """The points of object `name`'s lid knob and the boxes of the rest of it, or None when it has no knob: a
    collision geom that stands `KNOB_RISE` above all the others, is at most `KNOB_SIZE` across and sits near the
    middle of the footprint."""
    parts = scene.part_points(name)
    if len(parts) < 2:
        return None
    tops = np.array([float(p[:, 2].max()) for p in parts])
    k = int(np.argmax(tops))
    knob = parts[k]
    lo, hi = knob[:, :2].min(axis=0), knob[:, :2].max(axis=0)
    every = np.concatenate(parts)
    middle = 0.5 * (every[:, :2].min(axis=0) + every[:, :2].max(axis=0))
    if (
        tops[k] - float(np.delete(tops, k).max()) < KNOB_RISE
        or float(np.max(hi - lo)) > KNOB_SIZE
        or float(np.linalg.norm(0.5 * (lo + hi) - middle)) > KNOB_OFF_AXIS
    ):
        return None
    boxes = scene._geom_obbs(name)  # one box per collision geom, in the order of `part_points`
    return knob, boxes.select(np.arange(len(boxes)) != k)


def _knob_grasp(scene: Scene, name: str, others: OBBs, prefer: Grasp | None) -> Grasp | None:
    """Pinch the lid knob across its narrowest width, as deep as the hand fits without touching the rest of the
    object (its lid, its handle) or its neighbours; None when the object has no knob or no direction fits."""
    found = _lid_knob(scene, name)
    if found is None:
        return None
    knob, rest = found
    obstacles = OBBs.concat([others, rest])
    top = float(knob[:, 2].max())
    widths, centres = horizontal_widths(knob)
    best: tuple[float, Grasp] | None = None
    for j in range(len(ANGLES)):
        ang, xy = _middle_across(knob, j, centres)
        yaw = yaw_for_finger_axis(ang, 0.0)
        for depth in KNOB_DEPTHS:
            pos = np.array([xy[0], xy[1], top - depth])
            room = clearance(pos, yaw, obstacles, sweep_up=PREGRASP)
            if room > 0.002:
                break
        if room <= 0.002:
            continue
        # A deeper pinch holds better: a centimetre of knob is worth more than the room left above the lid.
        score = _score(room, yaw, ang, prefer, "knob") - 0.5 * float(widths[j]) + 0.5 * (top - float(pos[2]))
        if best is None or score > best[0]:
            best = (score, Grasp(pos, yaw, "knob", ang, room))
    return None if best is None else best[1]


def _rim_grasp(
    pts: np.ndarray,
    top: float,
    floor: float,
    others: OBBs,
    prefer: Grasp | None,
    reach: tuple[np.ndarray, np.ndarray] | None,
) -> Grasp:
    lo, hi = pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = 0.25 * float(np.sum(hi - lo))
    r_grip = radius - WALL
    best: tuple[float, Grasp] | None = None
    for theta in np.deg2rad(np.arange(0.0, 360.0, 15.0)):
        u = np.array([math.cos(theta), math.sin(theta)])
        xy = centre + u * r_grip
        yaw = yaw_for_finger_axis(float(theta), 0.0)
        for k, depth in enumerate(RIM_DEPTHS):
            # A flat rim (a plate's) is lower than the depth: the fingertips would hit the table and never close.
            pos = np.array([xy[0], xy[1], max(top - depth, floor + MIN_ABOVE_SUPPORT)])
            room = clearance(pos, yaw, others, sweep_up=PREGRASP)
            if room > 0.004:
                break
        score = _score(room, yaw, float(theta), prefer, "rim") - 0.002 * k
        if reach is not None:
            # The hand is at the grip point now and at place + (grip - centre) later; past a comfortable reach the
            # arm cannot hold the hand down and in place.
            base = reach[1]
            far_now = float(np.linalg.norm(xy - base)) - COMFORT_REACH
            far_then = float(np.linalg.norm(reach[0] + (xy - centre) - base)) - COMFORT_REACH
            score -= 0.5 * (max(far_now, 0.0) + max(far_then, 0.0))
        if best is None or score > best[0]:
            best = (score, Grasp(pos, yaw, "rim", float(theta), room, shallow=k > 0))
    assert best is not None
    return best[1]


def extraction_shift(scene: Scene, name: str, lift: float = 0.08) -> np.ndarray:
    """Horizontal move that frees object `name` to be lifted straight up by `lift`: zero when nothing hangs over it.

    A bowl at the back of an open drawer sits partly under the cabinet's top; lifting it straight catches its rim.
    Only obstacles that start above the object's lower part count (drawer walls and floors it can slide along do
    not); the smallest shift that clears the lifted object wins."""
    box = scene._object_obb(name)
    c, rot, half = box.center[0], box.rot[0], box.half[0]
    bottom = float(scene.box(name).lo[2])
    over = near(scene.obstacles(exclude=(name,)), c, 0.2)
    if len(over) == 0:
        return np.zeros(3)
    lo, _ = over.aabb()
    over = over.select(lo[:, 2] > bottom + 0.02)
    if len(over) == 0:
        return np.zeros(3)
    up = np.array([0.0, 0.0, 0.5 * lift])

    def gap(shift: np.ndarray) -> float:
        return float(separation(c + shift + up, rot, half + np.abs(rot.T @ up), over).min())

    if gap(np.zeros(3)) > 0.003:
        return np.zeros(3)
    for dist in (0.01, 0.02, 0.03, 0.04, 0.05, 0.06):
        best = None
        for ang in np.deg2rad(np.arange(0.0, 360.0, 22.5)):
            d = np.array([math.cos(ang), math.sin(ang), 0.0]) * dist
            g = gap(d)
            if g > 0.003 and (best is None or g > best[0]):
                best = (g, d)
        if best is not None:
            return best[1]
    return np.zeros(3)


def transit_height(scene: Scene, start: np.ndarray, end: np.ndarray, exclude: tuple[str, ...], radius: float) -> float:
    """Highest obstacle top under the straight xy path from `start` to `end`, widened by `radius`."""
    obs = scene.obstacles(exclude)
    if len(obs) == 0:
        return -np.inf
    lo, hi = obs.aabb()
    a, b = np.asarray(start[:2], dtype=np.float64), np.asarray(end[:2], dtype=np.float64)
    top = -np.inf
    for i in range(len(obs)):
        if _segment_hits_box(a, b, lo[i, :2] - radius, hi[i, :2] + radius):
            top = max(top, float(hi[i, 2]))
    return top


def _segment_hits_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Liang-Barsky clip of the segment a->b against the 2-D box [lo, hi]."""
    t0, t1 = 0.0, 1.0
    d = b - a
    for i in range(2):
        if abs(d[i]) < 1e-12:
            if a[i] < lo[i] or a[i] > hi[i]:
                return False
            continue
        ta, tb = (lo[i] - a[i]) / d[i], (hi[i] - a[i]) / d[i]
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return False
    return True
