"""01_mj_rne — exercises and checks (to be written)."""
from __future__ import annotations

from .base import Assignment

ASSIGNMENT = Assignment("01_mj_rne", "01_mj_rne", (), ())
