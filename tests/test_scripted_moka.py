"""The scripted expert's grasp of a moka pot and its spot on a shared region, on the real LIBERO simulator (LIBERO-10
task 8, "put both moka pots on the stove", init state 0; geometry only, no episode is run).

A moka pot is wider than the open fingers and has no rim to pinch (a rim pinch next to its handle bar misses): the
grasp is its lid knob, from above, with the hand clear of the pot's handle and lid. Both pots go to the stove's cook
region: the first is aimed off the centre so that the second still fits, and the second beside the first, both with
their origins inside the region (LIBERO's test) and their footprints `GAP` apart. Aimed at the centre, as before, the
second pot's footprint overlaps the first."""

from __future__ import annotations

import numpy as np
import pytest

from harness.pipeline.config import RunConfig
from harness.pipeline.worker import EpisodeRunner
from harness.plugins.scripted.grasp import plan_grasp
from harness.plugins.scripted.hand import FINGER_BOTTOM
from harness.plugins.scripted.obb import separation
from harness.plugins.scripted.scene import Scene
from harness.plugins.scripted.spot import GAP, _flat, _footprints, free_spot, inside

LONG_TWO_MOKA_POTS, INIT = 8, 0
POTS = ("moka_pot_1", "moka_pot_2")
COOK = "flat_stove_1_cook_region"


@pytest.fixture(scope="module")
def scene():
    config = RunConfig(suite="10", tasks=(LONG_TWO_MOKA_POTS,), inits=(INIT,), backbone="scripted", max_steps=10)
    runner = EpisodeRunner(config, run_id="test-scripted-moka", run_dir=None)
    env = runner.env_for(LONG_TWO_MOKA_POTS)
    env.prepare((), False)
    env.reset(runner.suite.init_states(LONG_TWO_MOKA_POTS)[INIT], 0)
    inner = env.observation(0, (), True).privileged.env
    yield Scene(inner.env if hasattr(inner, "env") else inner)
    runner.close()


@pytest.mark.parametrize("pot", POTS)
def test_a_moka_pot_is_taken_by_its_lid_knob(scene, pot):
    grasp = plan_grasp(scene, pot)
    parts = sorted(scene.part_points(pot), key=lambda p: float(p[:, 2].max()))
    knob, lid_top = parts[-1], float(parts[-2][:, 2].max())
    top = float(knob[:, 2].max())
    assert grasp.kind == "knob"
    assert grasp.room > 0.0  # the hand model touches neither the pot's handle and lid nor anything else
    assert grasp.pos[2] <= top - 0.005  # pinched from above, the pads over the knob's upper 1.5 cm
    assert grasp.pos[2] + FINGER_BOTTOM > lid_top  # the fingertips close over the lid, not into it
    assert np.linalg.norm(grasp.pos[:2] - knob[:, :2].mean(axis=0)) < 0.01


def _move_xy(scene: Scene, name: str, xy: np.ndarray) -> None:
    """Teleport object `name` (a free joint) so its origin stands at `xy`, on the region's surface."""
    joint = scene.env.get_object(name).joints[-1]
    qpos = np.array(scene.sim.data.get_joint_qpos(joint), dtype=np.float64)
    lift = float(scene.body_pos(name)[2] - scene.box(name).lo[2])
    region = scene.region(COOK)
    qpos[:3] = [xy[0], xy[1], float(region.pos[2] + region.half[2]) + lift + 0.001]
    scene.sim.data.set_joint_qpos(joint, qpos)
    scene.sim.forward()


def test_two_pots_share_the_cook_region(scene):
    region = scene.region(COOK)
    first = free_spot(scene, POTS[0], COOK, sharing=(POTS[1],))
    assert np.linalg.norm(first - region.pos[:2]) > 0.005  # moved off the centre to leave the second pot room
    assert inside(region, np.r_[first, region.pos[2]])
    _move_xy(scene, POTS[0], first)

    second = free_spot(scene, POTS[1], COOK, sharing=(POTS[0],))
    assert inside(region, np.r_[second, region.pos[2]])
    standing = _flat(scene._object_obb(POTS[0]))
    mine = _footprints(scene, POTS[1], np.array([second, region.pos[:2]]))
    gap_there = float(separation(mine.center[0], mine.rot[0], mine.half[0], standing).min())
    gap_at_centre = float(separation(mine.center[1], mine.rot[1], mine.half[1], standing).min())
    assert gap_there >= GAP - 1e-9
    assert gap_at_centre < 0.0  # the old aim, the region's centre, would put the second pot into the first
