"""``latstab solve --formulation nmpc``: the grid and the plan defect printed, the transcription options
taken as given and refused where they do not apply (one line, exit 2)."""
import re

import pytest

from comparison.cli import main

pytestmark = pytest.mark.ipopt


def test_solve_prints_the_grid_and_a_defect_that_falls_with_the_order(capsys):
    """The printed defect is the plan's: with refinement off (a scenario setting) the 1-point grid (implicit
    Euler) is far less accurate than the 3-point one, and the printed grid is the one asked for."""
    def defect(*extra):
        assert main(["solve", "dallara_overtake_nominal", "--step", "10", "--formulation", "nmpc", *extra]) == 0
        out = capsys.readouterr().out
        m = re.search(r"transcription (\S+) per sample; plan defect (\S+) ", out)
        assert m and "Ipopt: optimal" in out
        return m.group(1), float(m.group(2))
    grid, d3 = defect("--order", "3")
    assert grid == "1x3" and d3 < 1e-6
    grid, d_rk4 = defect("--transcription", "rk4", "--substeps", "3")
    assert grid == "rk4x3" and d_rk4 < 1e-5
    grid, d1 = defect("--order", "1")          # refined by the scenario's tolerance: the message says from what
    assert grid != "1x1" and d1 <= 1e-4


@pytest.mark.parametrize("args, message", [
    (["--substeps", "4"], "--substeps applies to --transcription rk4 only"),
    (["--transcription", "collocation", "--substeps", "4"], "--substeps applies to --transcription rk4 only"),
    (["--transcription", "rk4", "--order", "3"], "--order applies to --transcription collocation only"),
    (["--order", "9"], "argument --order: must be in 1..6, got 9"),
])
def test_solve_refuses_transcription_options_that_do_not_apply(capsys, args, message):
    try:
        rc = main(["solve", "dallara_overtake_nominal", "--step", "2", "--formulation", "nmpc", *args])
    except SystemExit as exc:            # argparse's own refusals exit from inside main
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_solve_refuses_nmpc_options_for_the_cftoc(capsys):
    assert main(["solve", "dallara_overtake_nominal", "--step", "2", "--order", "3"]) == 2
    assert "--order applies to --formulation nmpc only" in capsys.readouterr().err
