"""Bad outputs, scenarios, models and datasets: exit 2 with the file named, nothing half-written
(issue 14's regressions)."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from stlc.cli import EXIT_INPUT, EXIT_OK
from tests.support import CS2, run


def test_fmt_writes_through_a_symlink(tmp_path: Path) -> None:
    real = tmp_path / "real.stl"
    real.write_text("signal x\nspec s  =  x>0\n")
    link = tmp_path / "link.stl"
    link.symlink_to(real)
    assert run("fmt", "--write", str(link)).exit_code == EXIT_OK
    assert link.is_symlink() and real.read_text() == "signal x\nspec s = x > 0\n"


def test_out_that_cannot_hold_outputs_is_an_input_error(tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("mine")
    for out, message in ((afile, "is not a directory"), (afile / "sub", "cannot make the output directory")):
        r = run("synth", str(CS2), "--method", "mpc", "--episodes", "1", "--out", str(out))
        assert r.exit_code == EXIT_INPUT and message in r.output, r.output
    (tmp_path / "d" / "episodes.mcap").mkdir(parents=True)
    r = run("synth", str(CS2), "--method", "mpc", "--episodes", "1", "--out", str(tmp_path / "d"), "--force")
    assert r.exit_code == EXIT_INPUT and "is a directory" in r.output
    assert afile.read_text() == "mine"


def test_non_finite_and_malformed_scenarios_fail_before_any_output(tmp_path: Path) -> None:
    for text, message in (("lambda = nan\n", "'lambda': expected a finite number"),
                          ("[scene]\nregions = [ { name = 'A' } ]\n", "region 1: expected [x_low"),
                          ("[scene]\nsafe_set = { center = [2, 2] }\n", "'scene.safe_set'"),
                          ("[cbf]\nweights = [1, inf]\n", "expected positive numbers")):
        scenario = tmp_path / "s.toml"
        scenario.write_text(text)
        out = tmp_path / "out"
        r = run("synth", str(CS2), "--method", "mpc", "--episodes", "1", "--scenario", str(scenario),
                "--dynamics", "single-integrator", "--out", str(out))
        assert r.exit_code == EXIT_INPUT and message in r.output, (text, r.output)
        assert not out.exists()


def test_hostile_model_files_are_refused_without_allocating(tmp_path: Path) -> None:
    model = tmp_path / "m.pt"
    for payload, message in (({"format": "stlc-lstm-policy"}, "lacks its network description"),
                             ({"format": "stlc-lstm-policy", "config": {"n_states": 3, "n_controls": 2,
                               "hidden": 10**6, "layers": 2, "dropout": 0.5}, "state_dict": {}, "info": {}},
                              "'hidden' is 1000000")):
        torch.save(payload, model)
        r = run("eval", str(model), "--tests", "1", "--out", str(tmp_path / "e"))
        assert r.exit_code == EXIT_INPUT and message in r.output, r.output
    torch.save({"format": "stlc-lstm-policy", "x": object()}, model)  # needs pickle: refused as weights
    r = run("eval", str(model), "--tests", "1", "--out", str(tmp_path / "e"))
    assert r.exit_code == EXIT_INPUT and "weights_only" not in r.output and "not a model file" in r.output


def test_malformed_dataset_metadata_is_an_input_error(tmp_path: Path) -> None:
    data = tmp_path / "d"
    data.mkdir()
    for meta, message in (([1, 2], "not an stlc dataset"), ({"format": "stlc-dataset", "target": "many"},
                                                             "'target' is 'many'")):
        (data / "meta.json").write_text(json.dumps(meta))
        r = run("train", str(data), "--out", str(tmp_path / "m.pt"))
        assert r.exit_code == EXIT_INPUT and message in r.output, r.output


def test_train_makes_the_models_folder_first_and_refuses_a_folder_as_the_model(tmp_path: Path) -> None:
    """The model's folder is made before the training (it used to fail at the first checkpoint,
    after the imitation's epochs); a directory given as the model fails before any work."""
    data = tmp_path / "d"
    assert run("dataset", str(CS2), "--trajectories", "4", "--batch", "4", "--out", str(data)).exit_code == EXIT_OK
    small = ("--epochs", "2", "--hidden", "8", "--layers", "1", "--dagger-rounds", "0")
    model = tmp_path / "new" / "nested" / "m.pt"
    r = run("train", str(data), "--out", str(model), *small)
    assert r.exit_code == EXIT_OK, r.output
    assert model.is_file() and model.with_suffix(".checkpoint.pt").is_file()
    folder = tmp_path / "a-folder"
    folder.mkdir()
    r = run("train", str(data), "--out", str(folder), "--force", *small)
    assert r.exit_code == EXIT_INPUT and "is a directory" in r.output, r.output
    assert list(folder.iterdir()) == []
