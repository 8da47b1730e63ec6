"""`--executor ray` on a private local Ray instance: the same records as the local pool, and the same resume."""

from __future__ import annotations

import json

from harness.results.records import read_records, write_records_atomic
from tests import throughput_runs as runs


def test_ray_executor_gives_the_local_records_and_resumes(tmp_path):
    _, reference = runs.reference()
    out = tmp_path / "ray"
    assert runs.run(out, "--executor", "ray", "--workers", "2") == reference
    assert json.loads((out / "summary.json").read_text())["env_constructions"] == 2

    # An interrupted run: only the first two records reached the file. Resuming runs exactly the other two.
    kept = read_records(out / "records.jsonl")[:2]
    write_records_atomic(out / "records.jsonl", kept)
    done = runs.run_cli("run", "--resume", str(out), "--executor", "ray", "--workers", "1", "--no-progress")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "(2 already done)" in done.stderr
    assert runs.comparable(out) == reference


def test_a_crash_record_says_what_the_backbone_declares_under_either_executor(tmp_path):
    """One scheduler makes every crash record: under Ray as locally, a privileged backbone's says privileged."""
    for executor in ("local", "ray"):
        out = tmp_path / executor
        proc = runs.run_cli("run", "--suite", "spatial", "--tasks", "0", "--episodes", "1", "--max-steps", "12",
                            "--workers", "1", "--no-progress", "--plugin", "tests.faulty_plugins",
                            "--backbone", "test-crash-always", "--backbone-opt", "at_query=1",
                            "--backbone-opt", "privileged=true", "--retries", "0", "--executor", executor,
                            "--out", str(out))
        assert proc.returncode == 0, proc.stderr[-3000:]
        (record,) = read_records(out / "records.jsonl")
        assert record.error["type"] == "WorkerCrashed" and record.privileged is True, executor


def test_ray_actors_share_one_served_model(tmp_path):
    """A GPU backbone under Ray: the actors are clients of one model the driver serves (not a copy each), and the
    records are those of an in-process run."""
    from harness.results.records import read_records

    common = ("run", "--suite", "spatial", "--tasks", "0", "--episodes", "2", "--max-steps", "24", "--no-progress",
              "--plugin", "tests.serving_plugins", "--backbone", "gpu-cam", "--backbone-opt", "gpus=1")
    alone = runs.run_cli(*common, "--workers", "1", "--out", str(tmp_path / "alone"))
    assert alone.returncode == 0, alone.stderr[-3000:]
    shared = runs.run_cli(*common, "--executor", "ray", "--workers", "2", "--out", str(tmp_path / "ray"))
    assert shared.returncode == 0, shared.stderr[-3000:]
    manifest = json.loads((tmp_path / "ray" / "manifest.json").read_text())
    assert manifest["config"]["model_copies"] == "shared"
    assert manifest["backbone"]["shared_model"]["servers"] == 1
    assert manifest["backbone"]["shared_model"]["addresses"][0].startswith("127.0.0.1:")  # a private instance
    served = read_records(tmp_path / "ray" / "records.jsonl")
    assert all(r.backbone_report and r.backbone_report["round_trip_ms"] for r in served)  # answered by the server
    assert [r.comparable() for r in served] == [r.comparable() for r in read_records(tmp_path / "alone" / "records.jsonl")]


def test_a_cluster_s_actors_dial_the_address_they_can_reach(monkeypatch):
    from harness.cli import build_parser
    from harness.commands.run import config_from_args
    from harness.pipeline.shared_model import serving_host

    def config(*args: str):
        parsed = build_parser().parse_args(["run", "--suite", "spatial", "--plugin", "tests.serving_plugins",
                                            "--backbone", "gpu-cam", *args])
        return config_from_args(parsed)[0]

    assert serving_host(config("--executor", "ray")) == ("127.0.0.1", "127.0.0.1")
    monkeypatch.setenv("RCRM_HARNESS_SERVE_HOST", "10.0.0.7")
    assert serving_host(config("--executor", "ray", "--address", "ray://head:10001")) == ("10.0.0.7", "10.0.0.7")
    assert serving_host(config("--workers", "2")) == ("127.0.0.1", "127.0.0.1")  # the local pool: this machine


def test_a_cluster_route_that_is_loopback_is_refused_in_one_line(monkeypatch):
    """A head whose name resolves to another loopback address than the route's (an /etc/hosts alias of this
    machine) would make remote actors dial themselves: refused, naming the variable that fixes it."""
    import socket

    import pytest

    from harness.cli import build_parser
    from harness.commands.run import config_from_args
    from harness.errors import UsageError
    from harness.pipeline.shared_model import serving_host

    parsed = build_parser().parse_args(["run", "--suite", "spatial", "--plugin", "tests.serving_plugins",
                                        "--backbone", "gpu-cam", "--executor", "ray", "--address", "ray://head:10001"])
    config = config_from_args(parsed)[0]
    monkeypatch.delenv("RCRM_HARNESS_SERVE_HOST", raising=False)
    monkeypatch.setattr(socket, "gethostbyname", lambda name: "10.1.2.3")  # a head on the network ...

    class LoopbackRoute:  # ... reached, by this machine's routing, from a loopback address
        def __init__(self, *args): pass
        def __enter__(self): return self
        def __exit__(self, *exc): return False
        def connect(self, target): self.target = target
        def getsockname(self): return ("127.0.1.1", 5555)

    monkeypatch.setattr(socket, "socket", LoopbackRoute)
    with pytest.raises(UsageError, match="RCRM_HARNESS_SERVE_HOST"):
        serving_host(config)


LISTENERS = """
import json, sys
import psutil
from harness.cli import build_parser
from harness.commands.run import config_from_args
from harness.pipeline.executors.ray import RayTransport

config = config_from_args(build_parser().parse_args(["run", "--suite", "spatial", "--executor", "ray"]))[0]
transport = RayTransport(config, "ports", sys.argv[1])
transport.open(1)
ray = transport._ray
ray.get(ray.remote(lambda: 0).remote())  # a worker process: it listens too
try:
    procs = psutil.Process().children(recursive=True) + [psutil.Process()]
    found = []
    for proc in procs:
        try:
            found += [(proc.name(), c.laddr.ip) for c in proc.net_connections("inet") if c.status == "LISTEN"]
        except psutil.NoSuchProcess:
            pass
    print(json.dumps(found))
finally:
    transport.close([])
"""


def test_a_private_ray_instance_listens_on_the_loopback_only(tmp_path):
    """Every port a private instance opens (GCS, raylet, the workers', the runtime-env agent's) is bound to the
    loopback: Ray turns `_node_ip_address="127.0.0.1"` into the machine's network address unless told otherwise."""
    import subprocess
    import sys

    from tests.conftest import REPO

    proc = subprocess.run([sys.executable, "-c", LISTENERS, str(tmp_path)], capture_output=True, text=True,
                          timeout=300, cwd=str(REPO))
    assert proc.returncode == 0, proc.stderr[-3000:]
    listeners = json.loads(proc.stdout.strip().splitlines()[-1])
    names = {name for name, _ in listeners}
    assert {"gcs_server", "raylet"} <= names and len(listeners) >= 4, listeners
    open_ = [(name, ip) for name, ip in listeners if ip not in ("127.0.0.1", "::ffff:127.0.0.1", "::1")]
    assert not open_, f"Ray listens beyond the loopback: {open_}"
