"""The compiled-model cache gives the model the XML compiles to, field for field, and stays within its bound."""

from __future__ import annotations

import os
import time

import pytest

from harness.suites import compiled_models
from harness.suites.model_snapshot import ModelSnapshot

XML = """<mujoco><asset><texture name="t" type="2d" builtin="checker" width="64" height="64"/>
<material name="m" texture="t"/></asset><worldbody><body><freejoint/><geom size="{size}" material="m"/></body>
</worldbody></mujoco>"""


def test_a_cached_model_equals_the_compiled_one_and_an_unreadable_file_is_recompiled(tmp_path, monkeypatch):
    import mujoco

    monkeypatch.setenv(compiled_models.CACHE_ENV, str(tmp_path))
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the unreadable file's error to MUJOCO_LOG.TXT in the working directory
    fresh = mujoco.MjModel.from_xml_string(XML.format(size=0.1))
    first = compiled_models.compile_model(XML.format(size=0.1))  # compiles and writes
    (written,) = tmp_path.glob("*.mjb")
    second = compiled_models.compile_model(XML.format(size=0.1))  # reads
    for model in (first, second):
        snapshot = ModelSnapshot.take(fresh)
        assert snapshot.restore(model) == [] and snapshot.large_changed(model) == []
    other = compiled_models.compile_model(XML.format(size=0.2))  # another XML, another file, another model
    assert len(list(tmp_path.glob("*.mjb"))) == 2 and ModelSnapshot.take(fresh).restore(other) != []
    written.write_bytes(b"not a model")
    again = compiled_models.compile_model(XML.format(size=0.1))
    assert ModelSnapshot.take(fresh).restore(again) == [] and written.stat().st_size > 100


def test_the_cache_evicts_the_least_recently_used_and_can_be_turned_off(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled_models.CACHE_ENV, str(tmp_path))
    compiled_models.compile_model(XML.format(size=0.1))
    (old,) = tmp_path.glob("*.mjb")
    os.utime(old, (1, 1))
    monkeypatch.setenv(compiled_models.LIMIT_ENV, str(1.5 * old.stat().st_size / 1e9))  # room for one file
    compiled_models.compile_model(XML.format(size=0.2))
    (kept,) = tmp_path.glob("*.mjb")
    assert kept != old
    monkeypatch.setenv(compiled_models.CACHE_ENV, "off")
    compiled_models.compile_model(XML.format(size=0.3))
    assert list(tmp_path.glob("*.mjb")) == [kept]


def test_a_dead_writer_s_partial_file_is_removed_and_a_fresh_one_kept(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled_models.CACHE_ENV, str(tmp_path))
    dead = tmp_path / f"{'a' * 32}.x1.partial"  # untouched for longer than any write takes: its writer died
    live = tmp_path / f"{'b' * 32}.x2.partial"  # just written to: a write in progress (here or on another host)
    for path in (dead, live):
        path.write_bytes(b"half a model")
    old = time.time() - compiled_models.STALE_PARTIAL_S - 60
    os.utime(dead, (old, old))
    compiled_models.compile_model(XML.format(size=0.1))
    assert not dead.exists() and live.exists() and len(list(tmp_path.glob("*.mjb"))) == 1
    assert len(list(tmp_path.glob("*.partial"))) == 1  # the write itself left none behind


def test_a_libero_scene_from_the_cache_is_the_scene_libero_compiles(tmp_path, monkeypatch, spatial_suite):
    """The real thing: LIBERO-Spatial task 0's scene, textures and meshes included."""
    import mujoco

    from harness.suites.libero_reset import construct

    monkeypatch.setenv(compiled_models.CACHE_ENV, str(tmp_path))
    env, pristine, xml = construct(spatial_suite.bddl_file(0), 64)
    try:
        assert len(list(tmp_path.glob("*.mjb"))) == 1  # the construction wrote it
        cached = compiled_models.compile_model(xml)
        assert pristine.restore(cached) == [] and pristine.large_changed(cached) == []
        compiled = mujoco.MjModel.from_xml_string(xml)
        assert pristine.restore(compiled) == []
    finally:
        env.close()
