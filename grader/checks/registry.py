"""All assignments and their checks, by name."""
from __future__ import annotations

import functools

from .base import Assignment, Check


@functools.cache
def assignments() -> dict[str, Assignment]:
    from . import a01_mj_rne, a02_mass_matrix, a03_gravity_comp_lab, a04_computed_torque

    out = {}
    for mod in (a01_mj_rne, a02_mass_matrix, a03_gravity_comp_lab, a04_computed_torque):
        out[mod.ASSIGNMENT.name] = mod.ASSIGNMENT
    return out


def get(name: str) -> Assignment:
    try:
        return assignments()[name]
    except KeyError:
        raise KeyError(f"unknown assignment {name!r}; known: {', '.join(assignments())}") from None


def find(check_id: str) -> Check:
    for a in assignments().values():
        for c in a.checks:
            if c.id == check_id:
                return c
    raise KeyError(f"no check named {check_id!r}")
