"""Where a configured detector model lives: a path, or ``builtin:NAME`` for a model shipped in edge/data/models."""

from __future__ import annotations

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent.parent / "data" / "models"
SHIPPED_MODEL = "builtin:pothole-det"


def resolve_model(spec: str) -> Path:
    if spec.startswith("builtin:"):
        return MODELS_DIR / f"{spec.removeprefix('builtin:')}.onnx"
    return Path(spec).expanduser()


def shipped_model_path() -> Path:
    return resolve_model(SHIPPED_MODEL)
