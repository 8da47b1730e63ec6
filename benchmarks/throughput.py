"""Throughput benchmark (not a test): episodes per minute, from one run on one machine, same backbone, same episodes.

Rows, for a backbone that reads no camera (`scripted`, privileged) and for a small camera backbone (a randomly
initialised LeRobot ACT policy with 8-action chunks when `lerobot` is importable, else `bench-cam` from
`benchmarks/bench_backbone.py`):

1. naive: the official loop's work in one process: robosuite's hard reset every episode and both cameras rendered
   at every step by robosuite's own sensors (`RCRM_HARNESS_RESET=hard`, `--render every-step`);
2. the harness with one worker (on-demand rendering, fast reset, warm env);
3. the harness with one worker per core (and, for the camera backbone, the same with `LP_NUM_THREADS` = cores, to
   show the render-thread split);
4. the floor: the same episodes in one process, timed by the env itself: time inside `env.step` (physics and
   controller, plus the renders the backbone consumes, which are all the renders done) plus the backbone's own
   time. "(2) time / (4) time" is the episode wall time over that floor, in that same process and run.

Every row is measured the same way, from per-episode times (reset to last step, env construction excluded, as the
records' `wall_s`): episodes/min = workers x 60 x episodes / total episode time, i.e. the steady state of workers
kept busy (a run's tail and start-up are left out). As a cross-check, rows 2-3 also give the rate at which records
arrived after each worker's first one ("window"). Row 1 runs the first `--naive-episodes` init states only (it is
slow), so the ratio to row 2 is also given on those same init states. Peak memory of a worker is measured over
`--memory-episodes` episodes.

    python benchmarks/throughput.py                 # defaults: 12 / 8 episodes, 2 naive, 100 for memory
    /work/venv-ml/bin/python benchmarks/throughput.py   # with LeRobot installed: the ACT policy as camera backbone
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("RCRM_HARNESS_PLUGINS", "libero_suites,builtin_backbones,builtin_stressors,builtin_guards")
PLUGINS = ("benchmarks.bench_backbone",)
WAIT = 10


# ---------------------------------------------------------------------------------------------------------------
# Probes: each runs in its own process so GL starts with the render-thread count it is measuring.


def _probe_micro() -> dict[str, float]:
    from harness.suites.libero import SUITES

    suite = next(s for s in SUITES if s.name == "libero_spatial")()
    env = suite.make_env(0)
    env.reset(suite.init_states(0)[0], 0)
    for _ in range(5):
        env.step([0, 0, 0, 0, 0, 0, -1.0], frames=())
    t = time.perf_counter()
    for _ in range(60):
        env.step([0.1, 0, 0, 0, 0, 0, -1.0], frames=())
    step = (time.perf_counter() - t) / 60
    sim = env.raw_env().env.sim
    out = {"step_s": step}
    for cam in ("agentview", "robot0_eye_in_hand"):
        sim.render(camera_name=cam, width=256, height=256)
        t = time.perf_counter()
        for _ in range(8):
            sim.render(camera_name=cam, width=256, height=256)
        out[f"render_{cam}_s"] = (time.perf_counter() - t) / 8
    env.close()
    return out


def _probe_naive(config_json: str, episodes: int) -> dict[str, Any]:
    from harness.pipeline.config import RunConfig
    from harness.pipeline.plan import EpisodeSpec
    from harness.pipeline.worker import EpisodeRunner

    os.environ["RCRM_HARNESS_RESET"] = "hard"
    config = RunConfig(**json.loads(config_json), render="every-step")
    runner = EpisodeRunner(config, "naive", None)
    runner.env_for(0)
    out = []
    for i in range(episodes):
        r = runner.run(EpisodeSpec(i, 0, i, "unguarded", "none"))
        out.append({"init": i, "wall_s": r.wall_s, "steps": r.steps, "error": r.error})
    runner.close()
    return {"episodes": out}


def _probe_floor(config_json: str, episodes: int) -> dict[str, Any]:
    """The episodes of row 2 in one process, with the env's own clocks: time in `env.step` (physics, controller and
    the renders that were consumed, nothing else) plus the backbone's time is the floor; the episode wall time
    around it is what the harness adds (reset, observations, policy stack)."""
    from harness.pipeline.config import RunConfig
    from harness.pipeline.plan import EpisodeSpec
    from harness.pipeline.worker import EpisodeRunner

    config = RunConfig(**json.loads(config_json))
    runner = EpisodeRunner(config, "floor", None)
    env = runner.env_for(0)
    out = []
    for i in range(episodes):
        step_s, render_s = env.step_s, env.cameras.render_s
        r = runner.run(EpisodeSpec(i, 0, i, "unguarded", "none"))
        out.append({"wall_s": r.wall_s, "step_s": env.step_s - step_s, "render_s": env.cameras.render_s - render_s,
                    "backbone_s": r.backbone_s, "steps": r.steps, "renders": r.policy_queries})
    runner.close()
    return {"episodes": out}


def _probe_memory(config_json: str, episodes: int) -> dict[str, Any]:
    from harness.pipeline.config import RunConfig
    from harness.pipeline.plan import EpisodeSpec
    from harness.pipeline.worker import EpisodeRunner

    config = RunConfig(**json.loads(config_json))
    runner = EpisodeRunner(config, "memory", None)
    rss = []
    for i in range(episodes):
        runner.run(EpisodeSpec(i, 0, i % 50, "unguarded", "none"))
        rss.append(_status_kib("VmRSS"))
    peak = _status_kib("VmHWM")
    runner.close()
    return {"rss_kib": rss, "peak_kib": peak}


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def _run_probe(name: str, *args: str, env: dict[str, str] | None = None) -> dict[str, Any]:
    full = dict(os.environ)
    full.update(env or {})
    done = subprocess.run([sys.executable, __file__, "--probe", name, *args], capture_output=True, text=True,
                          env=full, cwd=str(REPO))
    if done.returncode != 0:
        raise RuntimeError(f"probe {name} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------------------------------------
# Harness runs, timed record by record.


def _config(backbone: str, opts: tuple, episodes: int, workers: int, max_steps: int | None) -> dict[str, Any]:
    return {"suite": "libero_spatial", "tasks": (0,), "inits": tuple(range(episodes)), "backbone": backbone,
            "backbone_opts": opts, "workers": workers, "plugins": PLUGINS, "max_steps": max_steps}


def _harness(config_kw: dict[str, Any], env: dict[str, str] | None = None) -> dict[str, Any]:
    from harness.pipeline.config import RunConfig
    from harness.pipeline.executors import make_executor
    from harness.pipeline.plan import plan

    config = RunConfig(**config_kw)
    saved = {k: os.environ.get(k) for k in (env or {})}
    os.environ.update(env or {})
    arrivals: list[tuple[float, Any]] = []
    try:
        executor = make_executor(config, "bench", tempfile.mkdtemp(prefix="rcrm-bench-"))
        start = time.monotonic()
        executor.run(plan(config), lambda r: arrivals.append((time.monotonic(), r)))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    n = min(config.workers, len(arrivals))
    times = [t for t, _ in arrivals]
    window = times[-1] - times[n - 1]
    records = [r for _, r in arrivals]
    busy = sum(r.wall_s for r in records)
    return {"records": records, "per_min": 60.0 * n * len(records) / busy,
            "window_per_min": 60.0 * (len(times) - n) / window if window > 0 else None,
            "total_s": times[-1] - start, "constructions": executor.env_constructions}


# ---------------------------------------------------------------------------------------------------------------


def _camera_backbone(folder: Path) -> tuple[str, tuple, str]:
    try:
        import lerobot  # noqa: F401
        import torch  # noqa: F401
    except ImportError:
        return "bench-cam", (), "bench-cam (benchmarks/bench_backbone.py: LeRobot is not installed here)"
    from tests.lerobot_policies import save_policy

    save_policy(folder, "act")
    return ("lerobot", (("n_action_steps", "8"), ("path", str(folder))),
            "lerobot ACT (random weights, resnet18 vision backbone, dim_model 32), 8-action chunks")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--probe", help=argparse.SUPPRESS)
    p.add_argument("--probe-args", nargs="*", default=[], help=argparse.SUPPRESS)
    p.add_argument("--episodes", type=int, default=12, help="episodes per harness run, no-camera backbone")
    p.add_argument("--camera-episodes", type=int, default=8, help="episodes per harness run, camera backbone")
    p.add_argument("--naive-episodes", type=int, default=2, help="episodes of the naive loop (slow)")
    p.add_argument("--memory-episodes", type=int, default=100)
    p.add_argument("--max-steps", type=int, default=None, help="policy steps per episode (default: the suite's 220)")
    p.add_argument("--skip", default="", help="comma list of rows to skip: naive,split,memory")
    args, rest = p.parse_known_args()
    from harness.infra.gl import ensure_gl

    ensure_gl()
    if args.probe:
        fn = {"micro": _probe_micro, "naive": _probe_naive, "memory": _probe_memory, "floor": _probe_floor}[args.probe]
        print(json.dumps(fn(*rest[:1], *map(int, rest[1:2])) if rest else fn()))
        return 0
    skip = set(filter(None, args.skip.split(",")))
    cores = os.cpu_count() or 1
    print(f"machine: {cores} cores; load average at start {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} "
          f"{os.getloadavg()[2]:.2f}", flush=True)
    micro = _run_probe("micro")
    print(f"physics step (no render) {micro['step_s'] * 1e3:.1f} ms; one 256x256 render: agentview "
          f"{micro['render_agentview_s'] * 1e3:.0f} ms, wrist {micro['render_robot0_eye_in_hand_s'] * 1e3:.0f} ms "
          f"(LP_NUM_THREADS unset: all cores)", flush=True)
    cam_name, cam_opts, cam_label = _camera_backbone(Path(tempfile.mkdtemp(prefix="rcrm-bench-act-")))
    cases = [("scripted", (), "scripted (privileged, no camera)", (), args.episodes),
             (cam_name, cam_opts, cam_label, ("agentview", "robot0_eye_in_hand"), args.camera_episodes)]
    rows = []
    for name, opts, label, cameras, episodes in cases:
        print(f"\n== {label}: {episodes} episodes, LIBERO-Spatial task 0", flush=True)
        naive = None
        if "naive" not in skip:
            k = min(args.naive_episodes, episodes)
            cfg = _config(name, opts, k, 1, args.max_steps)
            naive = _run_probe("naive", json.dumps(cfg), str(k))["episodes"]
            naive_s = sum(e["wall_s"] for e in naive)
            print(f"(1) naive: {k} episodes, {naive_s / k:.1f} s each ({sum(e['steps'] for e in naive)} steps) -> "
                  f"{60 * k / naive_s:.2f} episodes/min", flush=True)
        one = _harness(_config(name, opts, episodes, 1, args.max_steps))
        print(f"(2) 1 worker: {one['per_min']:.2f} episodes/min (window {_fmt(one['window_per_min'])}; "
              f"constructions {one['constructions']})", flush=True)
        many = _harness(_config(name, opts, episodes, cores, args.max_steps))
        print(f"(3) {cores} workers: {many['per_min']:.2f} episodes/min (window {_fmt(many['window_per_min'])}; "
              f"constructions {many['constructions']})", flush=True)
        split = None
        if cameras and "split" not in skip:
            split = _harness(_config(name, opts, episodes, cores, args.max_steps), env={"LP_NUM_THREADS": str(cores)})
            print(f"(3') {cores} workers with LP_NUM_THREADS={cores}: {split['per_min']:.2f} episodes/min "
                  f"(window {_fmt(split['window_per_min'])})", flush=True)
        eps = _run_probe("floor", json.dumps(_config(name, opts, episodes, 1, args.max_steps)), str(episodes))
        eps = eps["episodes"]
        floor_s = sum(e["step_s"] + e["backbone_s"] for e in eps)
        floor = 60.0 * len(eps) / floor_s
        overhead = sum(e["wall_s"] for e in eps) / floor_s
        print(f"(4) floor: {floor:.2f} episodes/min (same episodes in one process: physics+controller "
              f"{sum(e['step_s'] - e['render_s'] for e in eps) / len(eps):.1f} s, renders "
              f"{sum(e['render_s'] for e in eps) / len(eps):.1f} s, backbone {sum(e['backbone_s'] for e in eps) / len(eps):.2f} s "
              f"per episode; the harness's episode wall time is {overhead:.3f}x that)", flush=True)
        same = None
        if naive:
            by_init = {r.init_index: r.wall_s for r in one["records"]}
            same = sum(e["wall_s"] for e in naive) / sum(by_init[e["init"]] for e in naive)
        if naive:
            for e in naive:
                if e["error"]:
                    print(f"    naive episode {e['init']} error: {e['error']}", flush=True)
        rows.append({"label": label, "naive": 60 * len(naive) / sum(e["wall_s"] for e in naive) if naive else None,
                     "one": one["per_min"], "many": many["per_min"], "split": split and split["per_min"],
                     "floor": floor, "overhead": overhead, "same_init_ratio": same,
                     "successes": sum(r.success for r in one["records"]), "episodes": len(one["records"])})
    memory = None
    if "memory" not in skip:
        cfg = _config(cam_name, cam_opts, 50, 1, 16)
        memory = _run_probe("memory", json.dumps(cfg), str(args.memory_episodes))
    _print_table(rows, memory, cores)
    print(f"\nload average at end {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    return 0


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _print_table(rows: list[dict[str, Any]], memory: dict[str, Any] | None, cores: int) -> None:
    print("\n| backbone | (1) naive | (2) 1 worker | (3) " f"{cores} workers | (4) floor | (2)/(1) | (2)/(1) same inits "
          "| (2) time / (4) time | (3)/(2) | (3') LP=cores |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['label']} | {_fmt(r['naive'])} | {_fmt(r['one'])} | {_fmt(r['many'])} | {_fmt(r['floor'])} | "
              f"{_fmt(r['naive'] and r['one'] / r['naive'], 1)}x | {_fmt(r['same_init_ratio'], 1)}x | "
              f"{_fmt(r['overhead'], 3)}x | {_fmt(r['many'] / r['one'])}x | {_fmt(r['split'])} |")
    print("(episodes/minute; LIBERO-Spatial task 0; successes in row 2: "
          + ", ".join(f"{r['label'].split(' ')[0]} {r['successes']}/{r['episodes']}" for r in rows) + ")")
    if memory:
        rss = memory["rss_kib"]
        n = len(rss)
        print(f"\nworker memory over {n} episodes (camera backbone, 16 policy steps each): RSS after episode 1 "
              f"{rss[0] / 1024:.0f} MiB, after 10 {rss[min(9, n - 1)] / 1024:.0f} MiB, after {n} {rss[-1] / 1024:.0f} MiB;"
              f" peak {memory['peak_kib'] / 1024:.0f} MiB")


if __name__ == "__main__":
    raise SystemExit(main())
