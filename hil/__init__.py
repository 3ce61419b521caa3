"""hil: a hardware-in-the-loop co-simulation bench for driving-simulator motion cueing.

Where a vehicle's motion becomes a platform setpoint::

    scenario -> vehicle FMU -> hil.cueing (MPC / washout) -> hil.platform.kinematics (inverse)
             -> hil.can (CAN frames) -> hil.node -> platform FMU

See ``docs/conventions.md`` for units, axes, frames and signs.
"""

__version__ = "0.1.0"

from pathlib import Path as _Path

#: Repository root when running from a checkout (``configs/`` and ``fmus/`` live there).
REPO_ROOT = _Path(__file__).resolve().parent.parent
