"""unified_vla: one embodiment-prompted VLA policy for many robot bodies.

Layers (imports point down only):
    cli / stages            the user's surface
    rl, eval, training      orchestrate a stage
    models | data | envs    each stands alone on the layer below
    action_space, embodiment, presets, errors   the shared contracts
"""

import os
from importlib.metadata import PackageNotFoundError, version

# OpenMP threads that spin while waiting turn every MKL call into a stall when another process
# (a vectorised env, a data worker, a second DDP rank) holds a core: on 2 cores we measured a
# triangular solve at 1.5 s median with the default policy and 8 ms with PASSIVE. It only takes
# effect if set before torch is imported; a user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

try:
    __version__ = version("unified_vla")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+source"
