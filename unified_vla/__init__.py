"""unified_vla: one embodiment-prompted VLA policy for many robot bodies.

Layers (imports point down only):
    cli / stages            the user's surface
    rl, eval, training      orchestrate a stage
    models | data | envs    each stands alone on the layer below
    action_space, embodiment, presets, errors   the shared contracts
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("unified_vla")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+source"
