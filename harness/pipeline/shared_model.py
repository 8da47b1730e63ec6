"""One served model for all of a run's workers (`--model-copies shared`, the default for a GPU backbone).

A GPU backbone loaded in every worker would put N copies of the model on one GPU. Instead `run` starts one
`rcrm-harness serve` process per visible GPU (on a free port, ending with the run), and its workers (local
processes or Ray actors) build `RemoteBackbone` clients pointed at them: the simulators stay on the CPUs, the model on the GPU, and
the records are those of an in-process run (the client feeds the served backbone exactly what it reads in-process
and names it in the records). CPU-only backbones keep one copy per worker unless `--model-copies shared` is given.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.interfaces.backbone import Backbone
from harness.pipeline.config import RunConfig
from harness.errors import UsageError
from harness.interfaces.params import parse_params
from harness.interfaces.registry import Registry

MODEL_COPIES = ("auto", "shared", "per-worker")
READY_TIMEOUT_S = 1800.0  # loading a 7B checkpoint from a slow disk takes minutes; a server that dies is seen at once


def plan_workers(config: RunConfig, registry: Registry, workers_given: int | None) -> RunConfig:
    """Settle `--model-copies` and the default `--workers` for this backbone (a `UsageError` for what cannot fit)."""
    entry, params = _backbone(config, registry)
    gpus = int(entry.cls.gpu_count(params))
    cores = os.cpu_count() or 1
    mode = config.model_copies
    if mode == "auto":
        mode = "shared" if gpus > 0 else "per-worker"
    if mode == "shared" and entry.cls(params).spec().privileged:
        raise UsageError(f"--model-copies shared: backbone {config.backbone} is privileged (it reads the simulator, "
                         "which cannot be sent to a server); use --model-copies per-worker")
    if mode == "per-worker" and gpus > 0:
        workers = gpus if workers_given is None else workers_given
        if workers > gpus:
            raise UsageError(
                f"--workers {workers} --model-copies per-worker: {workers} copies of backbone {config.backbone} do not "
                f"fit on {gpus} visible GPU(s) (one model per GPU); drop --model-copies to share one served model "
                f"among the workers, or use --workers {gpus}")
    else:
        workers = cores if workers_given is None else workers_given
    return dataclasses.replace(config, workers=workers, model_copies=mode)


def uses_shared_model(config: RunConfig) -> bool:
    # `--workers 0` (in-process) has one copy anyway; Ray actors share the driver's servers like local workers.
    return config.model_copies == "shared" and config.executor in ("local", "ray") and config.workers >= 2


def serving_host(config: RunConfig) -> tuple[str, str]:
    """(address to bind, address the workers dial). Workers on this machine (the local pool, a private Ray
    instance) reach 127.0.0.1, and nothing else can. Actors on a Ray cluster's other nodes need this machine's
    address on the network that leads to the cluster: `RCRM_HARNESS_SERVE_HOST` names it, else it is the local
    address of the route to the head node (a UDP socket's `connect` picks the route and sends nothing)."""
    address = config.address if config.executor == "ray" else None
    if not address or address == "local":
        return "127.0.0.1", "127.0.0.1"
    chosen = os.environ.get("RCRM_HARNESS_SERVE_HOST")
    if not chosen:
        import socket

        head = address.split("://", 1)[-1].rsplit(":", 1)[0]
        try:
            # `auto` (`ray start` on this machine): the cluster's other nodes reach this machine on its default
            # route's address. Not gethostbyname(gethostname()): many /etc/hosts map that name to 127.0.1.1.
            target = "10.255.255.255" if head == "auto" else socket.gethostbyname(head)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.connect((target, 9))
                chosen = probe.getsockname()[0]
        except OSError as exc:
            raise UsageError(f"--model-copies shared on Ray cluster {address}: cannot find this machine's address "
                             f"for the cluster's nodes ({exc}); set RCRM_HARNESS_SERVE_HOST to it") from None
        if chosen.startswith("127.") and not target.startswith("127."):
            raise UsageError(f"--model-copies shared on Ray cluster {address}: this machine's route to the cluster "
                             f"is a loopback address ({chosen}), which other nodes cannot dial; set "
                             f"RCRM_HARNESS_SERVE_HOST to this machine's address on the cluster's network")
    return chosen, chosen


def make_backbone(config: RunConfig, entry_cls: type, params: Any) -> Backbone:
    """What a worker loads: the backbone itself, or a client of the run's shared model."""
    if not config.served_at:
        return entry_cls(params)
    from harness.serving.client import OpenPIParams, RemoteBackbone

    address = config.served_at[os.getpid() % len(config.served_at)]
    host, port = address.rsplit(":", 1)
    return RemoteBackbone(OpenPIParams(host=host, port=int(port), wait_s=60.0, as_served=True))


@dataclass
class SharedModel:
    """The server processes this run started (one per GPU), ended by their pids."""

    processes: list[subprocess.Popen]
    addresses: tuple[str, ...]
    logs: list[str]

    def describe(self) -> dict[str, Any]:
        return {"servers": len(self.processes), "addresses": list(self.addresses), "logs": self.logs,
                "protocol": "openpi websocket, rcrm-harness serve"}

    def stop(self) -> None:
        for proc in self.processes:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.processes:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)


def start_shared_model(config: RunConfig, gpus: int) -> SharedModel:
    """Start `max(gpus, 1)` servers of the run's backbone and wait until each serves (or fails, in one line).
    Their logs go to a fresh temporary folder: a server that fails leaves the run directory untouched."""
    import tempfile

    log_dir = Path(tempfile.mkdtemp(prefix="rcrm-shared-model-"))
    bind, dial = serving_host(config)
    processes: list[subprocess.Popen] = []
    ready_files: list[Path] = []
    logs: list[str] = []
    try:
        for i in range(max(gpus, 1)):
            ready = log_dir / f".shared-model-{i}.port"
            ready.unlink(missing_ok=True)
            log = log_dir / f"shared-model-{i}.log"
            cmd = [sys.executable, "-m", "harness.cli", "serve", "--backbone", config.backbone, "--host", bind,
                   "--port", "0", "--ready-file", str(ready), "--exit-with", str(os.getpid()),
                   # every worker holds a connection, and a reconnecting one may briefly hold two
                   "--max-connections", str(max(64, 2 * config.workers))]
            for key, value in config.backbone_opts:
                cmd += ["--backbone-opt", f"{key}={value}"]
            for plugin in config.plugins:
                cmd += ["--plugin", plugin]
            env = dict(os.environ)
            if gpus > 1:
                env["CUDA_VISIBLE_DEVICES"] = str(i)  # one GPU per server
            with open(log, "wb") as out:
                processes.append(subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env))
            ready_files.append(ready)
            logs.append(str(log))
        addresses = tuple(f"{dial}:{_wait_ready(p, r, Path(l))}" for p, r, l in zip(processes, ready_files, logs))
    except BaseException:
        SharedModel(processes, (), logs).stop()
        raise
    for r in ready_files:
        r.unlink(missing_ok=True)
    return SharedModel(processes, addresses, logs)


def _wait_ready(proc: subprocess.Popen, ready: Path, log: Path) -> int:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if ready.exists():
            return int(ready.read_text())
        if proc.poll() is not None:
            lines = [x for x in log.read_text(errors="replace").splitlines() if x.strip()]
            raise UsageError(f"the shared model server exited (code {proc.returncode}) before serving: "
                             f"{lines[-1] if lines else 'no output'} (log: {log})")
        time.sleep(0.2)
    raise UsageError(f"the shared model server did not serve within {READY_TIMEOUT_S:g} s (log: {log})")


def gpu_count(config: RunConfig, registry: Registry) -> int:
    entry, params = _backbone(config, registry)
    return int(entry.cls.gpu_count(params))


def _backbone(config: RunConfig, registry: Registry) -> tuple[Any, Any]:
    entry = registry.get("backbone", config.backbone)
    return entry, parse_params(entry.cls.Params, dict(config.backbone_opts), owner=f"backbone {config.backbone}")
