"""Policies on another machine: `--backbone openpi` against a server that knows only OpenPI's plain protocol,
`rcrm-harness serve`, and `run --workers N` sharing one served model. Real simulator, real websockets on 127.0.0.1,
OpenPI's own `openpi_client` as the reference for the wire format and the image preprocessing."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
from openpi_client import image_tools, msgpack_numpy

from harness.results.records import read_records
from tests.backbone_helpers import libero_observation
from tests.conftest import run_cli
from tests.openpi_test_server import METADATA, actions_for
from tests.serving import free_port, plain_server, rcrm_serve

OPENPI_KEYS = {"observation/image", "observation/wrist_image", "observation/state", "prompt"}
SHORT = ("--suite", "spatial", "--tasks", "0", "--workers", "1", "--no-progress")


def _run(out: Path, *args: str):
    result = run_cli("run", *SHORT, "--out", str(out), *args)
    assert result.returncode == 0, result.stderr[-3000:]
    return read_records(out / "records.jsonl")


def _log(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_each_query_is_what_openpis_libero_client_sends(tmp_path, spatial_suite):
    server = plain_server(tmp_path)
    try:
        records = _run(tmp_path / "run", "--episodes", "1", "--max-steps", "10", "--backbone", "openpi",
                       "--backbone-opt", f"port={server.port}", "--save-trajectories")
    finally:
        server.stop()
    (record,) = records
    log = _log(tmp_path / "openpi-test.jsonl")
    assert len(log) == 2 and record.policy_queries == 2 and record.steps == 10  # replan_steps 5, as OpenPI's client
    for entry in log:
        assert set(entry) - {"_actions"} == OPENPI_KEYS
        assert entry["observation/image"] == {"dtype": "|u1", "shape": [224, 224, 3]}
        assert entry["observation/wrist_image"] == {"dtype": "|u1", "shape": [224, 224, 3]}
        assert entry["observation/state"] == {"dtype": "<f8", "shape": [8]}
        assert entry["prompt"] == {"type": "str", "value": record.instruction}
    # The first query's pixels and state: OpenPI's LIBERO preprocessing of the same frame, by OpenPI's own code.
    from robosuite.utils.transform_utils import quat2axisangle

    obs = libero_observation(spatial_suite)
    sent = np.load(tmp_path / "openpi-test.npz")
    for key, camera in (("observation__image", "agentview"), ("observation__wrist_image", "robot0_eye_in_hand")):
        expected = image_tools.convert_to_uint8(image_tools.resize_with_pad(obs.images[camera], 224, 224))
        np.testing.assert_array_equal(sent[key], expected)
    robot = obs.robot
    state = np.concatenate((robot["robot0_eef_pos"], quat2axisangle(np.array(robot["robot0_eef_quat"])),
                            robot["robot0_gripper_qpos"]))
    np.testing.assert_array_equal(sent["observation__state"], state)
    # Executed: the first 5 of each reply's actions, in order.
    executed = np.load(tmp_path / "run" / record.trajectory)["executed"]
    np.testing.assert_array_equal(executed, np.concatenate([np.array(e["_actions"])[:5] for e in log]))
    np.testing.assert_array_equal(np.array(log[0]["_actions"]), actions_for(sent["observation__state"]))
    # Latency per query, and the server's own timing; its metadata in the manifest.
    assert len(record.backbone_report["round_trip_ms"]) == 2
    assert record.backbone_report["server_timing"] == [{"infer_ms": 1.5}] * 2
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["backbone"]["loaded"]["describe"]["server_metadata"] == json.loads(json.dumps(
        {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in METADATA.items()}))


def test_a_server_killed_mid_episode_is_an_error_record_and_the_next_episode_runs(tmp_path):
    server = plain_server(tmp_path, "--kill-at", "3")
    port = server.port
    restarted: list = []

    def restart() -> None:  # the server comes back on the same port once it is dead (once)
        server.proc.wait(timeout=300)
        restarted.append(plain_server(tmp_path, port=port, name="openpi-test-again"))

    watcher = threading.Thread(target=restart, daemon=True)
    watcher.start()
    try:
        first, second = _run(tmp_path / "run", "--episodes", "2", "--max-steps", "15", "--backbone", "openpi",
                             "--backbone-opt", f"port={port}", "--backbone-opt", "wait_s=60")
    finally:
        watcher.join(timeout=60)
        for s in [server, *restarted]:
            s.stop()
    assert first.error is not None and not first.success
    assert first.error["type"] == "ServerConnectionLost" and first.error["phase"] == "query"
    assert "lost during the query at step 10" in first.error["message"]
    assert first.steps == 10
    assert second.error is None and second.steps == 15 and second.policy_queries == 3
    assert second.backbone_report["reconnected"] is True


def test_an_unreachable_server_exits_2_with_one_line_before_the_run(tmp_path):
    port = free_port()
    out = tmp_path / "run"
    result = run_cli("run", *SHORT, "--episodes", "1", "--backbone", "openpi", "--backbone-opt", f"port={port}",
                     "--backbone-opt", "wait_s=1", "--out", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"error: openpi: no policy server at ws://127.0.0.1:{port} after waiting 1 s")
    assert not out.exists()


def _comparable(records, drop=()) -> list[dict]:
    out = []
    for r in records:
        d = r.comparable()
        for key in drop:
            d.pop(key)
        out.append(d)
    return out


def test_served_records_equal_in_process_records(tmp_path):
    """A backbone whose actions hash every frame and proprio it reads: through `rcrm-harness serve` (driven by
    `--backbone openpi`) and through run's own shared model (`--workers 2`, the GPU-backbone default), the records
    are those of the in-process run."""
    common = ("--plugin", "tests.serving_plugins", "--backbone-opt", "both=true", "--backbone-opt", "gpus=1")
    episode = ("--episodes", "2", "--max-steps", "24")
    alone = _run(tmp_path / "alone", *episode, "--backbone", "gpu-cam", *common)
    shared_out = tmp_path / "shared"
    result = run_cli("run", *SHORT[:-3], "--workers", "2", "--no-progress", "--out", str(shared_out), *episode,
                     "--backbone", "gpu-cam", *common)
    assert result.returncode == 0, result.stderr[-3000:]
    shared = read_records(shared_out / "records.jsonl")
    manifest = json.loads((shared_out / "manifest.json").read_text())
    assert manifest["config"]["model_copies"] == "shared" and manifest["backbone"]["shared_model"]["servers"] == 1
    assert all(r.backbone_report and r.backbone_report["round_trip_ms"] for r in shared)
    assert _comparable(shared) == _comparable(alone)
    server = rcrm_serve(tmp_path, "--backbone", "gpu-cam", "--api-key", "s3cret", *common)
    try:
        remote = _run(tmp_path / "remote", *episode, "--backbone", "openpi", "--backbone-opt", f"port={server.port}",
                      "--backbone-opt", "api_key=s3cret")
        from harness.serving.client import OpenPIParams, ServerUnreachable, connect

        with pytest.raises(ServerUnreachable, match="401"):
            connect(OpenPIParams(port=server.port, api_key="wrong"))
        # OpenPI's own client drives the harness server over the plain protocol.
        from openpi_client.websocket_client_policy import WebsocketClientPolicy

        client = WebsocketClientPolicy(host="127.0.0.1", port=server.port, api_key="s3cret")
        assert client.get_server_metadata()["rcrm_harness"]["backbone"] == "gpu-cam"
        # a deterministic served backbone: the client answers a re-query from its cache; a plain server resamples
        from harness.serving.client import resamples

        assert client.get_server_metadata()["rcrm_harness"]["stochastic"] is False
        assert not resamples(client.get_server_metadata()) and resamples({"policy": "pi0"})
        assert resamples({"rcrm_harness": {"stochastic": True}})
        image = np.zeros((224, 224, 3), np.uint8)
        reply = client.infer({"observation/image": image, "observation/wrist_image": image,
                              "observation/state": np.zeros(8), "prompt": "pick up the black bowl"})
        assert reply["actions"].shape == (8, 7) and reply["server_timing"]["batch_size"] == 1
    finally:
        server.stop()
    assert [r.backbone for r in remote] == ["openpi"] * 2
    assert _comparable(remote, drop=("backbone", "backbone_version")) == _comparable(alone, drop=("backbone", "backbone_version"))
    assert len({r.actions_digest for r in alone}) == 2  # two different episodes, not one answer twice


def test_the_wire_format_is_openpis(tmp_path):
    """Frames the harness packs decode with OpenPI's codec into the same values, and the other way round."""
    from harness.serving import wire

    value = {"a": np.arange(12, dtype=np.float32).reshape(3, 4)[:, ::2], "s": np.float64(2.5), "t": "x",
             "n": {"u": np.ones((2, 2), np.uint8)}}
    for decoded in (msgpack_numpy.unpackb(wire.pack(value)), wire.unpack(msgpack_numpy.packb(value))):
        np.testing.assert_array_equal(decoded["a"], value["a"])
        assert decoded["a"].dtype == np.float32 and decoded["s"] == 2.5 and decoded["t"] == "x"
        np.testing.assert_array_equal(decoded["n"]["u"], value["n"]["u"])
    with pytest.raises(ValueError):
        wire.pack({"o": np.array([object()])})
    rng = np.random.default_rng(0)
    for shape in ((256, 256, 3), (180, 320, 3), (300, 200, 3)):
        image = rng.integers(0, 256, shape, dtype=np.uint8)
        np.testing.assert_array_equal(wire.resize_with_pad(image, 224, 224), image_tools.resize_with_pad(image, 224, 224))


def _config(*args: str):
    from harness.cli import build_parser
    from harness.commands.run import config_from_args

    parsed = build_parser().parse_args(["run", "--suite", "spatial", "--plugin", "tests.serving_plugins", *args])
    return config_from_args(parsed)[0]


def test_workers_default_to_what_fits_and_more_copies_than_fit_is_one_line(tmp_path):
    import os

    cores = os.cpu_count() or 1
    gpu = ("--backbone", "gpu-cam", "--backbone-opt", "gpus=1")
    shared = _config(*gpu)
    assert (shared.model_copies, shared.workers) == ("shared", cores)  # simulators on every core, one model
    copies = _config(*gpu, "--model-copies", "per-worker")
    assert (copies.model_copies, copies.workers) == ("per-worker", 1)  # one model process per visible GPU
    cpu = _config("--backbone", "gpu-cam", "--backbone-opt", "gpus=0")
    assert (cpu.model_copies, cpu.workers) == ("per-worker", cores)  # CPU-only: the core count, as before
    result = run_cli("run", *SHORT[:-3], "--plugin", "tests.serving_plugins", *gpu, "--model-copies", "per-worker",
                     "--workers", "3", "--out", str(tmp_path / "run"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "3 copies of backbone gpu-cam do not fit on 1 visible GPU(s)" in result.stderr
    assert not (tmp_path / "run").exists()
    privileged = run_cli("run", *SHORT[:-3], "--model-copies", "shared", "--workers", "2", "--out", str(tmp_path / "p"))
    assert privileged.returncode == 2 and "privileged" in privileged.stderr and not (tmp_path / "p").exists()


def test_serve_refuses_what_cannot_be_served_in_one_line():
    privileged = run_cli("serve", "--backbone", "scripted", "--port", "0")
    assert privileged.returncode == 2 and len(privileged.stderr.strip().splitlines()) == 1
    assert "privileged" in privileged.stderr
    bad = run_cli("serve", "--backbone", "zero", "--max-batch", "0", "--port", "0")
    assert bad.returncode == 2 and "--max-batch 0: must be auto or an integer >= 1" in bad.stderr


def test_a_connection_lost_before_the_episode_s_first_answer_is_reopened(tmp_path, spatial_suite):
    """Before an episode's first answer the server holds nothing of it, so a lost link (a keepalive that timed out
    while the env was built) is reopened and the query sent again; after it, the loss is the episode's error."""
    from harness.interfaces.backbone import EpisodeContext
    from harness.serving.client import OpenPIParams, RemoteBackbone, ServerConnectionLost

    server = plain_server(tmp_path)
    try:
        backbone = RemoteBackbone(OpenPIParams(port=server.port, wait_s=30))
        backbone.load()
        backbone.reset("put the bowl on the plate", EpisodeContext(suite="libero_spatial", task_id=0, task_name="t0", init_index=0, seed=0, arm="unguarded", max_steps=20))
        obs = libero_observation(spatial_suite)
        backbone._ws.close()  # the link dies while the episode has had no answer
        assert backbone.act(obs).shape[1] == 7
        report = backbone.episode_report()
        assert "reconnected_before_first_query" in report and len(report["round_trip_ms"]) == 1
        backbone._ws.close()  # now the server has answered this episode once
        with pytest.raises(ServerConnectionLost, match="lost during the query"):
            backbone.act(obs)
    finally:
        server.stop()
