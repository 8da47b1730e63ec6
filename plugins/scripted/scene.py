"""Read-only geometry of a LIBERO scene, straight from the MuJoCo state: poses, boxes, contacts, the gripper.

Everything here is a pure function of the simulator state at the moment it is called, so a plan built from it
depends on nothing but that state. Boxes are axis-aligned bounds of an object's *collision* geoms in the world
frame (visual meshes are ignored: they are what a camera sees, not what a finger hits).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.plugins.scripted.obb import OBBs

GRIP_SITE = "gripper0_grip_site"
CONTROL_DT = 0.05  # robosuite control_freq = 20 Hz
_MESH, _BOX, _CYL, _SPHERE, _CAPSULE = 7, 6, 5, 2, 3


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the world frame."""

    lo: np.ndarray
    hi: np.ndarray

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo

    def expanded(self, margin: float) -> "Box":
        m = np.array([margin, margin, 0.0])
        return Box(self.lo - m, self.hi + m)

    def overlaps_xy(self, other: "Box") -> bool:
        return bool(np.all(self.lo[:2] <= other.hi[:2]) and np.all(other.lo[:2] <= self.hi[:2]))


@dataclass(frozen=True)
class Region:
    """A LIBERO site region (`<fixture>_top_region`, `basket_1_contain_region`, ...): centre, rotation, half sizes."""

    name: str
    pos: np.ndarray
    mat: np.ndarray
    half: np.ndarray | None


class Scene:
    """Geometry queries on one robosuite/LIBERO env (`OffScreenRenderEnv.env`)."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.sim = env.sim
        self.model = env.sim.model._model
        self.data = env.sim.data._data
        self._geoms: dict[str, np.ndarray] = {}
        self._local_points: dict[str, list[tuple[int, np.ndarray]]] = {}

    # -- robot -----------------------------------------------------------------------------------------------------
    def eef_pos(self) -> np.ndarray:
        return np.array(self.sim.data.get_site_xpos(GRIP_SITE))

    def eef_mat(self) -> np.ndarray:
        return np.array(self.sim.data.get_site_xmat(GRIP_SITE)).reshape(3, 3)

    def eef_vel(self) -> np.ndarray:
        """Linear velocity of the grip site in metres per control step."""
        return np.array(self.sim.data.get_site_xvelp(GRIP_SITE)) * CONTROL_DT

    def eef_angvel(self) -> np.ndarray:
        """Angular velocity of the grip site (world frame) in radians per control step."""
        return np.array(self.sim.data.get_site_xvelr(GRIP_SITE)) * CONTROL_DT

    def robot_base(self) -> np.ndarray:
        robot = self.env.robots[0]
        return np.array(self.sim.data.get_body_xpos(robot.robot_model.root_body))

    def gripper_width(self) -> float:
        """Finger joint separation: ~0.078 fully open, ~0 fully closed on nothing."""
        robot = self.env.robots[0]
        q = self.data.qpos[robot._ref_gripper_joint_pos_indexes]
        return float(q[0] - q[1])

    def grasping(self, name: str) -> bool:
        """Both fingers (pad or finger body) touch the object `name`: a thin rim is often pinched by the finger
        bodies rather than the pads, which robosuite's own `_check_grasp` (pads only) misses."""
        geoms = self.env.robots[0].gripper.important_geoms
        obj = self.env.get_object(name)
        return bool(self.env.check_contact(geoms["left_finger"], obj) and self.env.check_contact(geoms["right_finger"], obj))

    def touching_gripper(self, name: str) -> bool:
        """Any gripper geom touches the object `name`."""
        gripper = self.env.robots[0].gripper
        geoms = [g for group in gripper.important_geoms.values() for g in group]
        return bool(self.env.check_contact(geoms, self.env.get_object(name)))

    # -- objects ---------------------------------------------------------------------------------------------------
    def has_object(self, name: str) -> bool:
        return name in self.env.obj_body_id

    def object_names(self) -> list[str]:
        return list(self.env.objects_dict) + list(self.env.fixtures_dict)

    def is_fixture(self, name: str) -> bool:
        return name in self.env.fixtures_dict

    def body_pos(self, name: str) -> np.ndarray:
        return np.array(self.data.xpos[self.env.obj_body_id[name]])

    def body_mat(self, name: str) -> np.ndarray:
        return np.array(self.data.xmat[self.env.obj_body_id[name]]).reshape(3, 3)

    def _collision_geoms(self, name: str) -> np.ndarray:
        ids = self._geoms.get(name)
        if ids is None:
            root = self.env.obj_body_id[name]
            m = self.model
            in_tree = np.zeros(m.nbody, dtype=bool)
            in_tree[root] = True
            for b in range(root + 1, m.nbody):  # MuJoCo numbers children after their parents
                in_tree[b] = in_tree[m.body_parentid[b]]
            ids = np.array(
                [
                    g
                    for g in range(m.ngeom)
                    if in_tree[m.geom_bodyid[g]] and (m.geom_contype[g] != 0 or m.geom_conaffinity[g] != 0)
                ],
                dtype=np.int64,
            )
            self._geoms[name] = ids
        return ids

    def _geom_points(self, name: str) -> list[tuple[int, np.ndarray]]:
        """Per collision geom: points in the geom's frame whose hull bounds it (mesh vertices or box corners)."""
        pts = self._local_points.get(name)
        if pts is not None:
            return pts
        m = self.model
        pts = []
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        for g in self._collision_geoms(name):
            t = int(m.geom_type[g])
            s = m.geom_size[g]
            if t == _MESH:
                mid = int(m.geom_dataid[g])
                adr, num = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
                local = np.array(m.mesh_vert[adr : adr + num], dtype=np.float64)
            elif t == _BOX:
                local = corners * s[:3]
            elif t == _CYL:
                local = corners * np.array([s[0], s[0], s[1]])
            elif t == _CAPSULE:
                local = corners * np.array([s[0], s[0], s[0] + s[1]])
            elif t == _SPHERE:
                local = corners * s[0]
            else:  # planes and height fields bound nothing we grasp or avoid
                continue
            pts.append((int(g), local))
        self._local_points[name] = pts
        return pts

    def part_points(self, name: str) -> list[np.ndarray]:
        """World-frame points bounding each of the object's collision geoms, one array per geom."""
        return [local @ self.data.geom_xmat[g].reshape(3, 3).T + self.data.geom_xpos[g] for g, local in self._geom_points(name)]

    def points(self, name: str) -> np.ndarray:
        """World-frame points bounding the object's collision geoms (N x 3)."""
        out = self.part_points(name)
        if not out:
            p = self.body_pos(name)
            return p[None, :]
        return np.concatenate(out, axis=0)

    def box(self, name: str) -> Box:
        pts = self.points(name)
        return Box(pts.min(axis=0), pts.max(axis=0))

    def obstacles(self, exclude: tuple[str, ...] = ()) -> OBBs:
        """Oriented boxes of everything the hand could hit, except `exclude`: one box per collision geom of a
        fixture (a cabinet is hollow: its drawers and shelves matter), one box per movable object (in its body
        frame; small objects are nearly convex)."""
        parts = []
        for name in self.object_names():
            if name in exclude:
                continue
            if self.is_fixture(name):
                parts.append(self._geom_obbs(name))
            else:
                parts.append(self._object_obb(name))
        return OBBs.concat(parts)

    def _geom_obbs(self, name: str) -> OBBs:
        centers, rots, halves = [], [], []
        for g, local in self._geom_points(name):
            lo, hi = local.min(axis=0), local.max(axis=0)
            rot = self.data.geom_xmat[g].reshape(3, 3)
            centers.append(rot @ (0.5 * (lo + hi)) + self.data.geom_xpos[g])
            rots.append(rot)
            halves.append(0.5 * (hi - lo))
        if not centers:
            return OBBs.empty()
        return OBBs(np.array(centers), np.array(rots), np.array(halves), (name,) * len(centers))

    def _object_obb(self, name: str) -> OBBs:
        rot = self.body_mat(name)
        origin = self.body_pos(name)
        local = (self.points(name) - origin) @ rot
        lo, hi = local.min(axis=0), local.max(axis=0)
        center = rot @ (0.5 * (lo + hi)) + origin
        return OBBs(center[None], rot[None], (0.5 * (hi - lo))[None], (name,))

    def _geom_owner_mask(self, name: str) -> np.ndarray:
        mask = np.zeros(self.model.ngeom, dtype=bool)
        root = self.env.obj_body_id[name]
        in_tree = np.zeros(self.model.nbody, dtype=bool)
        in_tree[root] = True
        for b in range(root + 1, self.model.nbody):
            in_tree[b] = in_tree[self.model.body_parentid[b]]
        mask[in_tree[self.model.geom_bodyid]] = True
        return mask

    def touches_other_than_robot(self, name: str) -> bool:
        """The object `name` touches something that is neither itself nor the robot (a support, a wall)."""
        mine = self._geom_owner_mask(name)
        robot_root = self.model.body_rootid[self.sim.model.body_name2id(self.env.robots[0].robot_model.root_body)]
        robot = self.model.body_rootid[self.model.geom_bodyid] == robot_root
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if mine[g1] != mine[g2]:
                other = g2 if mine[g1] else g1
                if not robot[other]:
                    return True
        return False

    def in_contact(self, a: str, b: str) -> bool:
        return bool(self.env.check_contact(self.env.get_object(a), self.env.get_object(b)))

    # -- regions ---------------------------------------------------------------------------------------------------
    def has_region(self, name: str) -> bool:
        return name in self.env.object_sites_dict

    def region(self, name: str) -> Region:
        site = self.env.object_sites_dict[name]
        pos = np.array(self.sim.data.get_site_xpos(name))
        mat = np.array(self.sim.data.get_site_xmat(name)).reshape(3, 3)
        size = getattr(site, "size", None)
        half = None if size is None else np.abs(np.asarray(size, dtype=np.float64).reshape(-1)[:3])
        return Region(name=name, pos=pos, mat=mat, half=half)

    def region_parent(self, name: str) -> str | None:
        site = self.env.object_sites_dict[name]
        parent = getattr(site, "parent_name", None)
        return parent if parent in self.env.obj_body_id else None
