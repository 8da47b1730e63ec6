"""Serving benchmark (not a test): one model for many simulators, with a small LeRobot policy on this CPU.

1. records: the same episodes in-process and through a served model (run's own shared model, unbatched) must be
   identical (`comparable()`: everything but timings);
2. throughput and memory: 2 workers with a model copy each (`--model-copies per-worker`) vs 2 workers sharing one
   served model (`--model-copies shared`, unbatched) vs 2 workers against `rcrm-harness serve --max-batch auto`
   (batched); episodes/min from per-episode times (workers x 60 x episodes / total episode time) and the peak
   resident memory of the whole process tree (sampled every 0.2 s);
3. micro-batching: K = 1, 2, 4, 8 clients send one query each at the same moment to `rcrm-harness serve
   --max-batch auto`; the time until the last answer, against K lone queries sent one after another just before
   (median of the per-repeat ratios: adjacent measurements, so a loaded machine's drift cancels).

    /work/main/.venv/bin/python benchmarks/serving.py --episodes 4 --max-steps 80 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("RCRM_HARNESS_PLUGINS", "libero_suites,builtin_backbones,builtin_stressors,builtin_guards")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


def _tree_rss(pid: int) -> int:
    import psutil

    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return 0
    total = 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.NoSuchProcess:
            pass
    return total


def run(out: Path, args: list[str], also: tuple[int, ...] = ()) -> dict:
    """One `rcrm-harness run`, its wall time, per-episode throughput and peak memory of its process tree (and of
    the trees of `also`: a server started outside the run)."""
    from harness.results.records import read_records

    cmd = [sys.executable, "-m", "harness.cli", "run", "--out", str(out), "--no-progress", *args]
    started = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=str(REPO), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, _tree_rss(proc.pid) + sum(_tree_rss(pid) for pid in also))
        time.sleep(0.2)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(f"run failed: {proc.stderr.read()[-2000:]}")
    records = read_records(out / "records.jsonl")
    workers = int(args[args.index("--workers") + 1])
    episode_time = sum(r.wall_s for r in records)
    return {"records": records, "wall_s": wall, "peak_rss_mib": peak / 2**20,
            "episodes_per_min": workers * 60 * len(records) / episode_time,
            "errors": sum(r.error is not None for r in records)}


def serve(folder: Path, tmp: Path, *extra: str) -> tuple[subprocess.Popen, int]:
    ready = tmp / f"port-{time.monotonic_ns()}"
    cmd = [sys.executable, "-m", "harness.cli", "serve", "--backbone", "lerobot", "--backbone-opt", f"path={folder}",
           "--backbone-opt", "device=cpu", "--port", "0", "--ready-file", str(ready), *extra]
    proc = subprocess.Popen(cmd, cwd=str(REPO), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit("the server did not start")
        time.sleep(0.2)
    return proc, int(ready.read_text())


def curve(port: int, ks: list[int], repeats: int) -> list[dict]:
    import numpy as np

    from harness.interfaces.backbone import EpisodeContext, Observation
    from harness.serving.client import OpenPIParams, RemoteBackbone

    rng = np.random.default_rng(0)
    clients = []
    for i in range(max(ks)):
        c = RemoteBackbone(OpenPIParams(port=port))
        c.load()
        c.reset("put the black bowl on the plate", EpisodeContext("libero_spatial", 0, "t0", i, 0, "unguarded", 220))
        clients.append(c)
    obs = [Observation(images={cam: rng.integers(0, 256, (256, 256, 3), dtype=np.uint8)
                               for cam in ("agentview", "robot0_eye_in_hand")},
                       proprio=rng.normal(size=8), robot={}, step=0) for _ in clients]
    clients[0].act(obs[0])  # warm-up
    rows = []
    for k in ks:
        together, ratios, batches = [], [], []
        for _ in range(repeats):
            # K lone queries one after another, then the same K at once: adjacent, so the machine's load drifts little
            t0 = time.perf_counter()
            for i in range(k):
                clients[i].act(obs[i])
            lone = time.perf_counter() - t0
            barrier = threading.Barrier(k + 1)

            def ask(i: int) -> None:
                barrier.wait()
                clients[i].act(obs[i])

            threads = [threading.Thread(target=ask, args=(i,)) for i in range(k)]
            for t in threads:
                t.start()
            barrier.wait()
            t0 = time.perf_counter()
            for t in threads:
                t.join()
            together.append(time.perf_counter() - t0)
            ratios.append(together[-1] / lone)
            batches.append(max(c._report["server_timing"][-1]["batch_size"] for c in clients[:k]))
        rows.append({"k": k, "seconds": statistics.median(together), "vs_k_single": statistics.median(ratios),
                     "max_batch_seen": max(batches)})
    for c in clients:
        c.close()
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=4, help="init states of task 0 (default 4)")
    p.add_argument("--max-steps", type=int, default=80, help="policy steps per episode (default 80: 4 ACT queries)")
    p.add_argument("--repeats", type=int, default=3, help="repeats of each K of the batching curve")
    p.add_argument("--skip", default="", help="comma-separated: runs, curve")
    args = p.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    from tests.lerobot_policies import save_policy

    tmp = Path(tempfile.mkdtemp(prefix="rcrm-serving-bench-"))
    folder = save_policy(tmp / "act", "act")
    sys.stdout.reconfigure(line_buffering=True)
    load = os.getloadavg()[0]
    print(f"load average at start: {load:.2f}; cores: {os.cpu_count()}; tiny LeRobot ACT (resnet18, dim_model 32), "
          f"20-action chunks, cpu")
    base = ["--suite", "spatial", "--tasks", "0", "--episodes", str(args.episodes), "--max-steps", str(args.max_steps),
            "--backbone", "lerobot", "--backbone-opt", f"path={folder}", "--backbone-opt", "device=cpu"]
    if "runs" not in skip:
        results = {}
        results["alone (1 worker, in-process model)"] = run(tmp / "alone", base + ["--workers", "1"])
        results["2 workers, a model copy each"] = run(tmp / "copies", base + ["--workers", "2", "--model-copies", "per-worker"])
        results["2 workers, one served model (unbatched)"] = run(tmp / "shared", base + ["--workers", "2", "--model-copies", "shared"])
        proc, port = serve(folder, tmp, "--max-batch", "auto", "--max-wait-ms", "20")
        try:
            remote = base[:-4] + ["--backbone", "openpi", "--backbone-opt", f"port={port}", "--workers", "2"]
            results["2 workers, rcrm-harness serve --max-batch auto"] = run(tmp / "batched", remote, (proc.pid,))
        finally:
            proc.kill()
        reference = [r.comparable() for r in results["alone (1 worker, in-process model)"]["records"]]
        for name, res in results.items():
            recs = res["records"]
            same = [r.comparable() for r in recs] == reference
            if name.startswith("2 workers, rcrm-harness serve"):  # `--backbone openpi` names itself in records
                same = [dict(r.comparable(), backbone="lerobot", backbone_version=None) for r in recs] == [
                    dict(r, backbone_version=None) for r in reference]
            digests = sum(a.actions_digest == b["actions_digest"] for a, b in zip(recs, reference))
            print(f"{name}: {res['episodes_per_min']:.2f} episodes/min, run wall {res['wall_s']:.1f} s, peak RSS of "
                  f"the process tree {res['peak_rss_mib']:.0f} MiB, errors {res['errors']}, records identical to "
                  f"in-process: {same} ({digests}/{len(recs)} action digests equal)")
    if "curve" not in skip:
        proc, port = serve(folder, tmp, "--max-batch", "auto", "--max-wait-ms", "50")
        try:
            for row in curve(port, [1, 2, 4, 8], args.repeats):
                print(f"K={row['k']}: {row['seconds']:.2f} s for K concurrent queries, {row['vs_k_single']:.2f} of K "
                      f"lone queries timed just before (medians of {args.repeats}), largest batch {row['max_batch_seen']}")
        finally:
            proc.kill()
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    print(json.dumps({"tmp": str(tmp)}))


if __name__ == "__main__":
    main()
