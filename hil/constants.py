"""Physical constants, each declared once (layer 0: imports nothing of hil).

Gravity
-------
:data:`G_MPS2` is the gravitational acceleration of every model of the bench: the vehicle and
platform FMUs (their ``gravity_mps2`` parameter's start value, checked against this constant by
``tests/test_constants.py``), the perception model's tilt input, the washouts' tilt coordination,
the MPC's plant, the scenarios' specific force and the kinematics' head motion. The convention
(``docs/conventions.md``) is f = a − g with g = (0, 0, +G_MPS2) in I (z down), so a body at rest
feels f = (0, 0, −G_MPS2).

It is 9.81 m/s², the value of the thesis (Augusto & Loureiro 2009) and of every golden trace,
not the CGPM's standard gravity 9.80665 m/s² (the difference, 0.03 %, is below the spread of
local gravity on Earth, 9.78–9.83 m/s²). The unit ``"g"`` of a third-party FMU or a foreign trace
(:mod:`hil.units`) converts with the same constant, so that a recorded "−1 g" at rest is the
bench's own rest specific force exactly and a regression against a golden shows no offset.
"""

from __future__ import annotations

__all__ = ["G_MPS2"]

#: Gravitational acceleration of the bench's models and of the unit "g", m/s² (see above).
G_MPS2 = 9.81
