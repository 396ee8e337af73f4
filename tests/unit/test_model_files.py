"""Where the agents look for their models (common.model_files)."""

from pathlib import Path

import pytest

from common import model_files as mf


def test_model_dir_order(tmp_path, monkeypatch):
    monkeypatch.delenv(mf.ENV_MODEL_DIR, raising=False)
    assert mf.model_dir_candidates() == [mf.SOURCE_MODEL_DIR, mf.INSTALLED_MODEL_DIR]
    assert mf.INSTALLED_MODEL_DIR.parts[-3:] == ("share", "uavfuse", "models")
    monkeypatch.setenv(mf.ENV_MODEL_DIR, str(tmp_path))
    assert mf.model_dir() == tmp_path and mf.model_dir_candidates() == [tmp_path]


def test_radar_model_choice(tmp_path, monkeypatch):
    monkeypatch.setenv(mf.ENV_MODEL_DIR, str(tmp_path))
    monkeypatch.delenv(mf.ENV_RADAR_MODEL, raising=False)
    assert mf.radar_model_path() == (tmp_path / mf.RADAR_MODEL_NAME, mf.radar_model_path()[1])
    monkeypatch.setenv(mf.ENV_RADAR_MODEL, "/x/r.onnx")
    assert mf.radar_model_path() == (Path("/x/r.onnx"), "$UAVFUSE_RADAR_MODEL")
    assert mf.radar_model_path("cli.onnx") == (Path("cli.onnx"), "--model")


def test_require_model_raises_a_typed_error_naming_the_file(tmp_path):
    with pytest.raises(mf.ModelMissing) as err:
        mf.require_model(tmp_path / "nope.onnx", "--model")
    assert err.value.path == tmp_path / "nope.onnx" and "UAVFUSE_MODEL_DIR" in str(err.value)
    (tmp_path / "ok.onnx").write_bytes(b"x")
    assert mf.require_model(tmp_path / "ok.onnx", "--model") == tmp_path / "ok.onnx"
