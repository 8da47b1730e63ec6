"""Pick an OpenGL backend for offscreen MuJoCo rendering before robosuite is imported.

robosuite forces `MUJOCO_GL=egl` unless `osmesa` or `glx` is already set, so the choice must be made first. We try
EGL, then OSMesa, each in a throwaway subprocess (a failed GL initialisation can abort the process that tries it),
and export the first that works; workers inherit it.
"""

from __future__ import annotations

import os
import subprocess
import sys

from harness.errors import UsageError

CHECKED_ENV = "RCRM_HARNESS_GL_OK"
CANDIDATES = ("egl", "osmesa")
INSTALL_HINT = (
    "no OpenGL backend works for offscreen rendering (tried EGL and OSMesa). Install Debian's Mesa: "
    "sudo apt-get install -y libegl1 libgl1-mesa-dri  (EGL)  or  sudo apt-get install -y libosmesa6  (OSMesa)"
)
_PROBE = (
    "import mujoco\n"
    "ctx = mujoco.GLContext(16, 16)\n"
    "ctx.make_current()\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')\n"
    "r = mujoco.Renderer(m, 16, 16)\n"
    "d = mujoco.MjData(m)\n"
    "r.update_scene(d)\n"
    "r.render()\n"
    "print('ok')\n"
)


def _env_for(backend: str) -> dict[str, str]:
    env = dict(os.environ)
    env["MUJOCO_GL"] = backend
    env["PYOPENGL_PLATFORM"] = backend
    return env


# Probes started ahead of `ensure_gl` (`start_probe`), by backend.
_started: dict[str, subprocess.Popen] = {}


def _spawn_probe(backend: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _PROBE], env=_env_for(backend), stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)


def start_probe(candidates: tuple[str, ...] = CANDIDATES) -> None:
    """Start the probe of the backend `ensure_gl` will try first, so that it runs while the caller does its own
    start-up (building the registry takes as long); `ensure_gl` then only collects the answer."""
    if os.environ.get(CHECKED_ENV) and os.environ.get("MUJOCO_GL"):
        return
    backend = os.environ.get("MUJOCO_GL") or candidates[0]
    if backend not in _started:
        try:
            _started[backend] = _spawn_probe(backend)
        except OSError:
            pass  # `probe` tries again and says no


def probe(backend: str, timeout: float = 60.0) -> bool:
    try:
        proc = _started.pop(backend, None) or _spawn_probe(backend)
    except OSError:
        return False
    try:
        stdout, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return False
    return proc.returncode == 0 and "ok" in stdout


def ensure_gl(candidates: tuple[str, ...] = CANDIDATES) -> str:
    """Export a working backend (respecting a user's MUJOCO_GL) or raise `UsageError` naming the packages."""
    if os.environ.get(CHECKED_ENV) and os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    requested = os.environ.get("MUJOCO_GL")
    order = (requested,) if requested else candidates
    for backend in order:
        if probe(backend):
            os.environ["MUJOCO_GL"] = backend
            os.environ["PYOPENGL_PLATFORM"] = backend
            os.environ[CHECKED_ENV] = "1"
            return backend
    if requested:
        raise UsageError(f"MUJOCO_GL={requested} does not work here; unset it to let rcrm-harness choose. {INSTALL_HINT}")
    raise UsageError(INSTALL_HINT)
