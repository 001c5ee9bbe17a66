"""04_computed_torque — exercises and checks (to be written)."""
from __future__ import annotations

from .base import Assignment

ASSIGNMENT = Assignment("04_computed_torque", "04_computed_torque", (), ())
