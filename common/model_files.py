"""Where the agents' model files are: one model directory, found the same way by every agent.

The shipped models live in ``deploy/models`` in the source tree; ``pip install .`` (a
normal, non-editable install) copies that folder to ``<prefix>/share/uavfuse/models``
(``[tool.setuptools.data-files]`` in ``pyproject.toml``; ``<prefix>`` is the virtual
environment). The model directory is, in this order:

1. ``$UAVFUSE_MODEL_DIR`` when set (and then only it);
2. ``deploy/models`` beside the code (a source checkout or an editable install);
3. ``<prefix>/share/uavfuse/models`` (an installed wheel).

One model file can be named directly instead: ``$UAVFUSE_CAMERA_MODEL`` (the detector) and
``$UAVFUSE_RADAR_MODEL`` (the radar classifier), or each agent's ``--model``. A model that
is named (by an env variable or ``--model``) or expected in the model directory and is not
there is :class:`ModelMissing`, which the agents turn into exit code
``exitcodes.MODEL_MISSING``: never a silent fallback to uniform class scores.
"""

from __future__ import annotations

import os
import sysconfig
from pathlib import Path

__all__ = [
    "ENV_CAMERA_MODEL",
    "ENV_MODEL_DIR",
    "ENV_RADAR_MODEL",
    "INSTALLED_MODEL_DIR",
    "RADAR_MODEL_NAME",
    "SOURCE_MODEL_DIR",
    "ModelMissing",
    "model_dir",
    "model_dir_candidates",
    "radar_model_path",
    "require_model",
]

ENV_MODEL_DIR = "UAVFUSE_MODEL_DIR"
ENV_CAMERA_MODEL = "UAVFUSE_CAMERA_MODEL"
ENV_RADAR_MODEL = "UAVFUSE_RADAR_MODEL"
RADAR_MODEL_NAME = "radar_classifier.onnx"
SOURCE_MODEL_DIR = Path(__file__).resolve().parents[1] / "deploy" / "models"
INSTALLED_MODEL_DIR = Path(sysconfig.get_path("data")) / "share" / "uavfuse" / "models"


class ModelMissing(FileNotFoundError):
    """A model file that was named or expected is not there.

    Attributes
    ----------
    path : the file (or directory) looked for.
    how : how it was chosen (``--model``, ``$UAVFUSE_RADAR_MODEL``, ``model directory``).
    """

    def __init__(self, path: Path | str, how: str):
        self.path = Path(path)
        self.how = how
        super().__init__(f"model missing: {self.path} (chosen by {how}; set {ENV_MODEL_DIR} to the folder "
                         f"holding the models, or name the file with --model)")


def model_dir_candidates() -> list[Path]:
    """The folders looked in, in order (``$UAVFUSE_MODEL_DIR`` alone when it is set)."""
    env = os.environ.get(ENV_MODEL_DIR)
    if env:
        return [Path(env)]
    return [SOURCE_MODEL_DIR, INSTALLED_MODEL_DIR]


def model_dir() -> Path:
    """The model directory: the first candidate that exists (else the first, for messages)."""
    candidates = model_dir_candidates()
    return next((d for d in candidates if d.is_dir()), candidates[0])


def radar_model_path(cli_model: str | None = None) -> tuple[Path, str]:
    """The radar classifier to load and how it was chosen: ``--model``, env, or the model directory."""
    if cli_model:
        return Path(cli_model), "--model"
    env = os.environ.get(ENV_RADAR_MODEL)
    if env:
        return Path(env), f"${ENV_RADAR_MODEL}"
    return model_dir() / RADAR_MODEL_NAME, f"model directory ({ENV_MODEL_DIR} or the default)"


def require_model(path: Path | str | None, how: str) -> Path:
    """``path`` as a :class:`Path` when it is a file; raises :class:`ModelMissing` otherwise."""
    if path is None:
        raise ModelMissing(model_dir(), how)
    p = Path(path)
    if not p.is_file():
        raise ModelMissing(p, how)
    return p
