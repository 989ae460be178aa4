"""Recordings: a run with a push, a UDE toggle, a wind change and a checkpoint swap replays bit
for bit; a recording naming a checkpoint the models folder lacks is refused with its sha256."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from sim_core.recording import Recording, load_recording, record_scenario, replay, to_npz
from sim_core.scenario import ScenarioError, parse_scenario

from support import REPO

RUN = """
name: recorded
trajectory: figure8
duration: 0.8
seed: 21
events:
  - {at: 0.1, action: add, name: push, disturbance: {kind: force, force: [2, 0, 0], duration_s: 0.2, ramp_s: 0.05}}
  - {at: 0.15, action: add, name: wind, disturbance: {kind: wind, wind_velocity: [4, 0, 0]}}
  - {at: 0.2, action: add, name: turb, disturbance: {kind: dryden, mean_wind: [3, 1, 0], wind_speed_20ft: 8}}
  - {at: 0.3, action: ude, enabled: false}
  - {at: 0.35, action: remove, name: wind}
  - {at: 0.35, action: add, name: wind2, disturbance: {kind: wind, wind_velocity: [0, -5, 0], ramp_s: 0.1}}
  - {at: 0.4, action: checkpoint, name: acc2026_authors}
  - {at: 0.5, action: ude, enabled: true}
  - {at: 0.6, action: noise, enabled: false}
"""


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tr, log, rec = record_scenario(parse_scenario(RUN))
    path = tmp_path_factory.mktemp("rec") / "run.json"
    path.write_text(rec.model_dump_json(indent=1))
    return tr.to_npz_dict(), rec, path


def test_replay_is_bit_identical(recorded):
    d, rec, path = recorded
    again = load_recording(path)
    assert again == rec and len(again.commands) == 9 and again.steps == 80
    assert [c.step for c in again.commands] == [10, 15, 20, 30, 35, 35, 40, 50, 60]
    assert set(again.checkpoints) == {"", "acc2026_authors"}
    assert again.checkpoints["acc2026_authors"].sha256 == hashlib.sha256((REPO / "models" / "acc2026_authors.pt").read_bytes()).hexdigest()
    tr, log = replay(again)
    r = tr.to_npz_dict()
    assert float(np.abs(r["x"] - d["x"]).max()) == 0.0
    for k in ("delta", "zeta_cmd", "attitude", "ude_T_hat"):
        assert np.array_equal(r[k], d[k]), k
    # not vacuous: without its commands the run is another one
    bare = replay(again.model_copy(update={"commands": again.commands[:3]}))[0].to_npz_dict()
    assert float(np.abs(bare["x"] - d["x"]).max()) > 1e-4


def test_a_missing_or_changed_checkpoint_is_refused_with_its_sha256(recorded, tmp_path):
    _, rec, _ = recorded
    need = rec.checkpoints["acc2026_authors"].sha256
    folder = tmp_path / "models"
    folder.mkdir()
    shutil.copy(REPO / "models" / "ccm_default.pt", folder)
    with pytest.raises(ScenarioError, match=f"needs 'acc2026_authors' .acc2026_authors.pt, sha256 {need}.; the models folder .* has no acc2026_authors.pt"):
        replay(rec, models_dir=folder)
    shutil.copy(REPO / "models" / "ccm_default.pt", folder / "acc2026_authors.pt")  # same name, other bytes
    with pytest.raises(ScenarioError, match=f"with sha256 {need}; .* has sha256 [0-9a-f]{{64}}"):
        replay(rec, models_dir=folder)


def test_bad_recordings_are_one_line(recorded, tmp_path):
    _, rec, _ = recorded
    doc = json.loads(rec.model_dump_json())
    doc["commands"][0]["event"]["action"] = "teleport"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ScenarioError, match=r"bad.json: commands.0.event: Input tag 'teleport'"):
        load_recording(bad)
    doc = json.loads(rec.model_dump_json())
    del doc["checkpoints"]["acc2026_authors"]
    with pytest.raises(ValueError, match="checkpoints: no sha256 for 'acc2026_authors'"):
        Recording.model_validate(doc)


def test_cli_record_and_replay(tmp_path, capsys):
    from slungsim.cli import main

    sc = tmp_path / "s.yaml"
    sc.write_text(RUN)
    out, rec, again = tmp_path / "a.npz", tmp_path / "r.json", tmp_path / "b.npz"
    assert main(["simulate", "--scenario", str(sc), "--duration", "0.45", "--record", str(rec), "--quiet", "--out", str(out)]) == 0
    capsys.readouterr()
    assert load_recording(rec).steps == 45 and len(load_recording(rec).commands) == 7  # cut short
    assert main(["replay", str(rec), "--compare", str(out), "--quiet", "--out", str(again)]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["max_abs_dx"] == 0.0
    assert main(["simulate", "--record", str(rec), "--quiet", "--out", str(out)]) == 2
    assert "--record needs --scenario" in capsys.readouterr().err


def test_an_npz_holding_the_traces_replays_against_them(recorded, tmp_path, capsys):
    """The live service's download: the recording inside the run's traces, of which a ring may
    hold only the last rows; the replay compares itself with the rows there are."""
    from slungsim.cli import main

    d, rec, _ = recorded
    tail = {k: v[30:] for k, v in d.items()}
    path = tmp_path / "run.npz"
    path.write_bytes(to_npz(rec, tail))
    assert load_recording(path) == rec
    assert main(["replay", str(path), "--quiet", "--out", str(tmp_path / "again.npz")]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["max_abs_dx"] == 0.0 and summary["compared_rows"] == 50
    tail["x"][5, 0] += 1e-9
    path.write_bytes(to_npz(rec, tail))
    assert main(["replay", str(path), "--quiet", "--out", str(tmp_path / "again.npz")]) == 4
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["max_abs_dx"] > 0
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(ScenarioError, match=r"bad.npz: an npz without a recording"):
        load_recording(bad)
