"""``latstab model show`` output against the Python API."""
import json

import pytest

import numpy as np

import vehicle as V
from comparison.cli import main


def test_model_show_json_matches_api(capsys):
    assert main(["model", "show", "dallara_av21", "--speed", "50", "--format", "json", "--variant", "paper"]) == 0
    out = json.loads(capsys.readouterr().out)
    p = V.load_vehicle("dallara_av21")
    m = V.linear_model(p, V.straight_operating_point(p, 50.0), variant="paper")
    d = V.discretize(m, 0.05)
    assert out["states"] == list(m.states) and out["inputs"] == list(m.inputs)
    for key, want in (("A", m.A), ("B", m.B), ("E", m.E), ("D", m.D), ("C_phi", m.C_phi), ("Ad", d.Ad), ("Bd", d.Bd)):
        assert np.allclose(out[key], want, rtol=0, atol=0), key


def test_model_show_table_names_rows(capsys):
    assert main(["model", "show", "general_ev", "--speed", "22.2", "--torque", "0", "0", "100", "100"]) == 0
    text = capsys.readouterr().out
    assert "omega_rr" in text and "torque_fl" in text and "spectral radius" in text


def test_model_show_bad_input_is_one_line(capsys, tmp_path):
    assert main(["model", "show", str(tmp_path / "none.toml"), "--speed", "10"]) == 2
    err = capsys.readouterr().err
    assert "none.toml" in err and "file not found" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main(["model", "show", "general_ev", "--speed", "0.2"])
    assert exc.value.code == 2 and "--speed: must be a finite number in [1, 150]" in capsys.readouterr().err
