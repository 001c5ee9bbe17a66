"""02_mass_matrix — exercises and checks (to be written)."""
from __future__ import annotations

from .base import Assignment

ASSIGNMENT = Assignment("02_mass_matrix", "02_mass_matrix", (), ())
