"""A --params path resolves against the working directory; a path written in
a scene file against the scene file's folder."""
import json
from pathlib import Path

from app.cli import main
from metric.params import PARAMS_DIR

SCENES = Path(__file__).resolve().parents[1] / "assets" / "scenes"


def renamed_params(path, name):
    text = (PARAMS_DIR / "kitchen.toml").read_text().replace('name = "kitchen"', f'name = "{name}"')
    path.write_text(text)
    return path


def test_params_on_the_command_line_is_relative_to_the_working_directory(capsys, tmp_path, monkeypatch):
    renamed_params(tmp_path / "fit.toml", "from-cwd")
    monkeypatch.chdir(tmp_path)
    assert main(["metric", "--scene", "cornell", "--res", "8x8", "--params", "fit.toml", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["params"] == "from-cwd"
    assert Path(doc["params_file"]).resolve() == (tmp_path / "fit.toml").resolve()
    (tmp_path / "sub").mkdir()
    renamed_params(tmp_path / "sub" / "deep.toml", "deep")
    assert main(["metric", "--scene", "cornell", "--res", "8x8", "--params", "sub/deep.toml", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["params"] == "deep"
    # A missing file is named as the user gave it, not under assets/scenes.
    assert main(["metric", "--scene", "cornell", "--res", "8x8", "--params", "nope.toml"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("nope.toml: no such parameter file") and "assets" not in err


def test_params_named_in_a_scene_file_is_relative_to_the_scene_folder(capsys, tmp_path, monkeypatch):
    folder = tmp_path / "scenes"
    folder.mkdir()
    text = (SCENES / "cornell.toml").read_text().replace('metric = "office"', 'metric = "local.toml"')
    assert 'metric = "local.toml"' in text
    (folder / "box.toml").write_text(text)
    renamed_params(folder / "local.toml", "next-to-scene")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["metric", "--scene", str(folder / "box.toml"), "--res", "8x8", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["params"] == "next-to-scene"
    # --params still overrides it, relative to the working directory.
    renamed_params(elsewhere / "mine.toml", "mine")
    assert main(["metric", "--scene", str(folder / "box.toml"), "--res", "8x8", "--params", "mine.toml",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["params"] == "mine"
