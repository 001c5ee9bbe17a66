from .base import Assignment, ArtifactCheck, Exercise, FunctionCheck, Verdict  # noqa: F401
