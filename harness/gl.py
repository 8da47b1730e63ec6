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


def probe(backend: str, timeout: float = 60.0) -> bool:
    try:
        out = subprocess.run(
            [sys.executable, "-c", _PROBE], env=_env_for(backend), capture_output=True, text=True, timeout=timeout
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return out.returncode == 0 and "ok" in out.stdout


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
