"""One resolver for the models folder: --models-dir, $SLUNGSIM_MODELS_DIR, the shipped folder;
bare names resolve in it, paths are taken as given."""

from __future__ import annotations

import shutil

import pytest

import sim_core
from sim_core import assets
from sim_core.ccm.checkpoint import load_checkpoint

from support import REPO


@pytest.fixture
def user_models(tmp_path, monkeypatch):
    """A user's own folder holding one checkpoint under a new name; no env var set."""
    monkeypatch.delenv(assets.ENV_MODELS_DIR, raising=False)
    folder = tmp_path / "my_models"
    folder.mkdir()
    shutil.copy(REPO / "models" / "acc2026_authors.pt", folder / "mine.pt")
    return folder


def test_shipped_folder_is_the_default(user_models):
    assert assets.models_dir() == REPO / "models"
    assert assets.web_assets_dir() == REPO / "web_assets"
    assert (assets.web_assets_dir() / "quadrotor.obj").is_file()
    assert assets.checkpoint_path(None) == REPO / "models" / "ccm_default.pt"


def test_override_beats_env_beats_shipped(user_models, tmp_path, monkeypatch):
    other = tmp_path / "other"
    other.mkdir()
    monkeypatch.setenv(assets.ENV_MODELS_DIR, str(user_models))
    assert assets.models_dir() == user_models
    assert assets.models_dir(other) == other


def test_missing_folder_is_named(user_models, tmp_path, monkeypatch):
    with pytest.raises(NotADirectoryError, match="--models-dir"):
        assets.models_dir(tmp_path / "nope")
    monkeypatch.setenv(assets.ENV_MODELS_DIR, str(tmp_path / "gone"))
    with pytest.raises(NotADirectoryError, match="SLUNGSIM_MODELS_DIR"):
        assets.models_dir()


def test_bare_names_resolve_in_the_folder(user_models, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert assets.checkpoint_path("mine.pt", user_models) == user_models / "mine.pt"
    assert assets.checkpoint_path("mine", user_models) == user_models / "mine.pt"
    # a folder without ccm_default.pt falls back to the authors' networks, and says so when empty
    with pytest.raises(FileNotFoundError, match="no checkpoint in the models folder"):
        assets.checkpoint_path(None, user_models)
    with pytest.raises(FileNotFoundError, match=r"available: mine\.pt"):
        assets.checkpoint_path("theirs.pt", user_models)


def test_a_path_is_taken_as_given(user_models, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.pt").write_bytes(b"a file in the working directory wins over the folder")
    assert assets.checkpoint_path("mine.pt", user_models).resolve() == tmp_path / "mine.pt"
    # with a directory part it is a path even when missing: the loader reports it
    assert assets.checkpoint_path("sub/ccm_default.pt", user_models).as_posix() == "sub/ccm_default.pt"


def test_python_api_and_cli_use_it(user_models, tmp_path, monkeypatch):
    monkeypatch.setenv(assets.ENV_MODELS_DIR, str(user_models))
    m = sim_core.ccm.load("mine")
    ref, _ = load_checkpoint(user_models / "mine.pt")
    assert all((a == b).all() for a, b in zip(m.state_dict().values(), ref.state_dict().values()))
    from slungsim.cli import main

    out = tmp_path / "o.npz"
    assert main(["simulate", "--duration", "0.05", "--checkpoint", "mine", "--out", str(out), "--quiet"]) == 0
    assert out.is_file()
    assert main(["simulate", "--duration", "0.05", "--checkpoint", "ccm_default", "--out", str(out), "--quiet"]) == 2
