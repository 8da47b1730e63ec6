"""Articulated fixtures as the expert sees them: which joint a goal atom names, where it is, which way it moves.

LIBERO names an articulated part either by a region (`wooden_cabinet_1_top_region`: a site that lists the drawer's
slide joint) or by the object itself (`microwave_1`, `flat_stove_1`: the fixture's own joints). Both resolve here to
one `Joint`: its MuJoCo id, its qpos, its axis in the world, the body it moves, and the qpos the goal asks for, read
from the fixture's own articulation ranges (the very numbers LIBERO's predicates compare against), so a skill never
hard-codes a fixture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.plugins.scripted.scene import Scene

SLIDE, HINGE = 2, 3  # mjtJoint
# Range keys of a fixture's `object_properties["articulation"]`, per predicate: (goal range, opposite range).
RANGES = {
    "open": ("default_open_ranges", "default_close_ranges"),
    "close": ("default_close_ranges", "default_open_ranges"),
    "turnon": ("default_turnon_ranges", "default_turnoff_ranges"),
    "turnoff": ("default_turnoff_ranges", "default_turnon_ranges"),
}
GOAL_MARGIN = 0.25  # aim this far into the goal range (as a fraction of its width) past its inner edge
NARROW = 0.05


@dataclass(frozen=True)
class Joint:
    name: str
    jid: int
    kind: int  # SLIDE | HINGE
    qadr: int
    body: int  # the body the joint moves (the drawer, the door, the knob)
    fixture: str  # the fixture that owns it


def joint_names(scene: Scene, name: str) -> list[str]:
    """The slide and hinge joints a goal argument stands for: a region's listed joints, else its object's (an
    object's free joint is how it lies on the table, not an articulation)."""
    env = scene.env
    if name in env.object_sites_dict:
        site = env.object_sites_dict[name]
        joints = list(getattr(site, "joints", None) or [])
        if not joints:
            parent = getattr(site, "parent_name", None)
            return joint_names(scene, parent) if parent in env.obj_body_id else []
    elif name in env.obj_body_id:
        joints = [j for j in (getattr(env.get_object(name), "joints", None) or []) if isinstance(j, str)]
    else:
        return []
    m = scene.sim.model
    return [j for j in joints if int(scene.model.jnt_type[m.joint_name2id(j)]) in (SLIDE, HINGE)]


def owner(scene: Scene, name: str) -> str:
    """The fixture a region or object belongs to."""
    site = scene.env.object_sites_dict.get(name)
    parent = getattr(site, "parent_name", None) if site is not None else None
    return parent if parent is not None else name


def joint(scene: Scene, name: str) -> Joint:
    """The (first) articulated joint behind goal argument `name`; `ValueError` when it has none."""
    m = scene.model
    for jn in joint_names(scene, name):
        jid = scene.sim.model.joint_name2id(jn)
        return Joint(jn, jid, int(m.jnt_type[jid]), int(m.jnt_qposadr[jid]), int(m.jnt_bodyid[jid]), owner(scene, name))
    raise ValueError(f"scripted: {name!r} has no slide or hinge joint to articulate")


def qpos(scene: Scene, j: Joint) -> float:
    return float(scene.data.qpos[j.qadr])


def axis(scene: Scene, j: Joint) -> np.ndarray:
    """The joint's axis in the world frame (a slide moves along it; a hinge turns about it, right-handed)."""
    return np.array(scene.data.xaxis[j.jid])


def anchor(scene: Scene, j: Joint) -> np.ndarray:
    return np.array(scene.data.xanchor[j.jid])


def goal_qpos(scene: Scene, j: Joint, predicate: str) -> tuple[float, float]:
    """(qpos to aim for, sign of the motion towards it): inside the predicate's range, past its inner edge."""
    props = scene.env.get_object(j.fixture).object_properties["articulation"]
    want, other = (np.asarray(props[k], dtype=np.float64) for k in RANGES[predicate])
    sign = 1.0 if want.mean() > other.mean() else -1.0
    width = float(want.max() - want.min())
    inner = want.min() if sign > 0 else want.max()
    # A narrow range (a drawer shut, a knob at its stop) is aimed at its middle; a wide one a quarter in.
    aim = float(want.mean()) if width < NARROW else inner + sign * GOAL_MARGIN * width
    lo, hi = scene.model.jnt_range[j.jid]
    if hi > lo:  # never aim past the joint's own limits
        aim = float(np.clip(aim, lo, hi))
    return float(aim), sign


def body_geoms(scene: Scene, body: int) -> list[int]:
    """Collision geoms on `body` itself."""
    m = scene.model
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] == body and (m.geom_contype[g] or m.geom_conaffinity[g])]


def geom_corners(scene: Scene, g: int) -> np.ndarray:
    """The 8 world corners of a box geom (other shapes: of their bounding box)."""
    m, d = scene.model, scene.data
    half = np.asarray(m.geom_size[g][:3], dtype=np.float64)
    t = int(m.geom_type[g])
    if t == 5:  # cylinder: radius, radius, half height
        half = np.array([half[0], half[0], half[1]])
    elif t == 2:
        half = np.full(3, half[0])
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    return (signs * half) @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
