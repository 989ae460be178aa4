"""Where the shipped data lies: the models folder (checkpoints and their cards), the scenario
and campaign files and the scene's meshes. The one place that locates them, for the CLI, the service and the Python API.

The models folder is, in order:
1. an explicit ``models_dir`` (``--models-dir`` on the command line),
2. the environment variable ``SLUNGSIM_MODELS_DIR``,
3. the shipped checkpoints: ``models/`` of a source checkout, or the copy an installed wheel
   carries (``slungsim/models`` in site-packages).
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_MODELS_DIR = "SLUNGSIM_MODELS_DIR"
DEFAULT_CHECKPOINT = "ccm_default.pt"
AUTHORS_CHECKPOINT = "acc2026_authors.pt"
CHECKPOINT_SUFFIX = ".pt"

_ROOT = Path(__file__).resolve().parents[1]  # the checkout, or site-packages when installed


def _shipped(name: str) -> Path:
    """``name`` (models, scenarios, campaigns or web_assets) beside the code in a checkout, else inside the wheel."""
    for folder in (_ROOT / name, _ROOT / "slungsim" / name):
        if folder.is_dir():
            return folder
    return _ROOT / name  # neither: callers report the missing folder by this path


def shipped_models_dir() -> Path:
    """The folder of the checkpoints that ship with slungsim."""
    return _shipped("models")


def scenarios_dir() -> Path:
    """The folder of the shipped scenario files (``scenarios/``)."""
    return _shipped("scenarios")


def campaigns_dir() -> Path:
    """The folder of the shipped campaign documents (``campaigns/``)."""
    return _shipped("campaigns")


def web_assets_dir() -> Path:
    """The folder of the scene's meshes (the drone's OBJ)."""
    return _shipped("web_assets")


def models_dir(override: str | os.PathLike | None = None) -> Path:
    """The models folder in effect: ``override``, else $SLUNGSIM_MODELS_DIR, else the shipped one.

    Raises NotADirectoryError when the chosen folder does not exist.
    """
    chosen = override if override is not None else os.environ.get(ENV_MODELS_DIR) or None
    if chosen is None:
        return shipped_models_dir()
    path = Path(chosen).expanduser()
    if not path.is_dir():
        source = "--models-dir" if override is not None else f"${ENV_MODELS_DIR}"
        raise NotADirectoryError(f"models folder {str(path)!r} ({source}) is not a directory")
    return path


def default_checkpoint(folder: Path) -> str:
    """The file name of the folder's default checkpoint: ``ccm_default.pt``, else the authors'
    networks (whether that file is there or not)."""
    return DEFAULT_CHECKPOINT if (folder / DEFAULT_CHECKPOINT).is_file() else AUTHORS_CHECKPOINT


def checkpoint_path(name_or_path: str | os.PathLike | None, models: Path | None = None) -> Path:
    """The checkpoint file a user means: an existing path as given, else a bare name in the models
    folder ('.pt' added when missing), else the folder's default (``ccm_default.pt``, falling
    back to the authors' networks). Raises FileNotFoundError naming what was looked for.
    """
    folder = models if models is not None else models_dir()
    if name_or_path is None:
        if (folder / (name := default_checkpoint(folder))).is_file():
            return folder / name
        raise FileNotFoundError(f"no checkpoint in the models folder {str(folder)!r}; pass --checkpoint PATH")
    given = Path(name_or_path).expanduser()
    if given.exists() or given.name != str(name_or_path):
        return given  # a path: the loader says what is wrong with it, if anything
    name = given.name if given.suffix else given.name + CHECKPOINT_SUFFIX
    if (folder / name).is_file():
        return folder / name
    known = ", ".join(sorted(p.name for p in folder.glob(f"*{CHECKPOINT_SUFFIX}"))) or "none"
    raise FileNotFoundError(
        f"no checkpoint file {str(name_or_path)!r}: not a path here, and not in the models folder "
        f"{str(folder)!r} (available: {known})"
    )


SCENARIO_SUFFIXES = (".yaml", ".yml", ".json")


def scenario_path(name_or_path: str | os.PathLike) -> Path:
    """The scenario file a user means: an existing path as given, else a bare name among the
    shipped scenarios ('.yaml' tried when there is no suffix). Raises FileNotFoundError."""
    given = Path(name_or_path).expanduser()
    if given.exists() or given.name != str(name_or_path):
        return given
    folder = scenarios_dir()
    for name in [given.name] if given.suffix else [given.name + s for s in SCENARIO_SUFFIXES]:
        if (folder / name).is_file():
            return folder / name
    known = ", ".join(sorted(p.stem for p in folder.glob("*") if p.suffix in SCENARIO_SUFFIXES)) or "none"
    raise FileNotFoundError(
        f"no scenario file {str(name_or_path)!r}: not a path here, and not a shipped scenario (available: {known})"
    )
