"""Offscreen rendering on CPU, with no display.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` once, at ``import mujoco``. The default
(``glfw``) aborts on a headless machine; ``egl`` works with Mesa's llvmpipe software renderer,
which the Debian packages already provide (``osmesa`` would need ``libosmesa6``). So every env
module imports this one first: it sets ``egl`` unless the user chose a backend themselves.

highway-env draws with pygame: ``SDL_VIDEODRIVER=dummy`` makes every frame black, so we never
set it (pygame's own default works headless for ``rgb_array``).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")


def _preload_triton() -> None:
    """Load triton's LLVM before Mesa's llvmpipe loads its own.

    Measured here: once an EGL context exists (Mesa llvmpipe), a later ``import triton``
    (torch imports it lazily, e.g. ``torch._dynamo`` under lerobot) segfaults the process;
    in the other order both work. Loading it first costs ~0.6 s and only where it is installed.
    """
    import importlib.util

    if importlib.util.find_spec("triton") is not None:
        try:
            import triton  # noqa: F401
        except Exception:  # noqa: BLE001  (a broken triton must not break rendering)
            pass


_preload_triton()

import mujoco  # noqa: E402  (must come after MUJOCO_GL is set)
import numpy as np  # noqa: E402

from unified_vla.errors import ConfigError  # noqa: E402

MIN_RESOLUTION = 64
MAX_RESOLUTION = 224
DEFAULT_RESOLUTION = 64


def check_resolution(resolution: int | tuple[int, int], source: str | None = None) -> tuple[int, int]:
    """(height, width) of camera images; the suite supports 64..224 pixels a side."""
    if isinstance(resolution, (int, np.integer)) and not isinstance(resolution, bool):
        size = (int(resolution), int(resolution))
    elif isinstance(resolution, (tuple, list)) and len(resolution) == 2:
        size = (int(resolution[0]), int(resolution[1]))
    else:
        raise ConfigError("resolution", resolution, "an int or (height, width)", source=source)
    if not all(MIN_RESOLUTION <= s <= MAX_RESOLUTION for s in size):
        raise ConfigError(
            "resolution", resolution, f"each side must be in [{MIN_RESOLUTION}, {MAX_RESOLUTION}] pixels", source=source
        )
    return size


def _ensure_egl_display() -> None:
    """Re-initialise MuJoCo's EGL display if another library terminated it.

    MuJoCo initialises ``EGL_DEFAULT_DISPLAY`` once, at import; SDL (pygame, under highway-env)
    shares that display and terminates it on ``pygame.quit()``. ``eglInitialize`` on a live
    display is a no-op, so calling it before each new renderer is safe.
    """
    if os.environ.get("MUJOCO_GL") != "egl":
        return
    from mujoco import egl

    if egl.EGL_DISPLAY is not None:  # None until MuJoCo's first context
        egl.EGL.eglInitialize(egl.EGL_DISPLAY, None, None)


class CameraRig:
    """Renders a fixed list of named MJCF cameras into uint8 images, one renderer for all views.

    The scene files set ``shadowsize="0" offsamples="0"``: the default 4096 shadow map costs
    ~55 ms a frame on the software renderer, against ~1-3 ms without it.
    """

    def __init__(self, model: mujoco.MjModel, cameras: dict[str, str], resolution: tuple[int, int]) -> None:
        height, width = resolution
        if model.vis.global_.offwidth < width or model.vis.global_.offheight < height:
            raise ConfigError(
                "resolution", resolution, f"the scene's offscreen buffer is {model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        self.views = tuple(cameras)
        self._camera_ids = {}
        for view, camera_name in cameras.items():
            camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name)
            if camera_id < 0:
                raise ConfigError("camera", camera_name, f"no such camera in the scene (view {view})")
            self._camera_ids[view] = camera_id
        _ensure_egl_display()
        self._renderer = mujoco.Renderer(model, height=height, width=width)

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        images = {}
        for view, camera_id in self._camera_ids.items():
            self._renderer.update_scene(data, camera=camera_id)
            images[view] = self._renderer.render().copy()  # [h, w, 3] uint8
        return images

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class RendersCameras:
    """Mixin for the MuJoCo envs: ``render()`` is the embodiment's first camera, ``close()`` frees GL.

    The env sets ``self.cameras`` (a ``CameraRig``), ``self.data`` and ``self.embodiment``.
    """

    def render(self):
        if self.render_mode == "rgb_array":
            return self.cameras.render(self.data)[self.embodiment.cameras[0]]
        return None

    def close(self) -> None:
        self.cameras.close()
