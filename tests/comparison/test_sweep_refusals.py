"""Sweep-file refusals name the sweep file and the exact key: a random table's doubled key, a random
table without n, and the element of a list-valued key (its index in brackets)."""
import pytest

from comparison.sweep import SweepFileError, load_sweep


def _refusal(tmp_path, body: str) -> str:
    f = tmp_path / "s.toml"
    f.write_text('scenario = "dallara_overtake_nominal"\n' + body)
    with pytest.raises(SweepFileError) as err:
        load_sweep(f)
    msg = str(err.value)
    assert msg.startswith(f"{f}: "), msg
    return msg[len(f"{f}: "):]


def test_a_random_key_given_quoted_and_dotted_is_named_under_random(tmp_path):
    msg = _refusal(tmp_path, '[random]\nn = 3\n"run.speed" = [40.0, 50.0]\nrun.speed = [40.0, 50.0]\n')
    assert msg == "field 'random.run.speed': given twice (quoted and dotted)"


def test_an_empty_random_table_asks_for_n(tmp_path):
    assert _refusal(tmp_path, "[random]\n") == "field 'random.n': required key is missing"


@pytest.mark.parametrize("where, bad", [(0, '"x"'), (3, "-1.0")])
def test_a_bad_element_of_a_list_valued_key_is_named_by_its_index(tmp_path, where, bad):
    """controller.Q is a list per run: its element is refused as fixed.controller.Q[i]."""
    q = ["1.0"] * 6
    q[where] = bad
    msg = _refusal(tmp_path, f'[fixed]\n"controller.Q" = [{", ".join(q)}]\n')
    assert msg.startswith(f"field 'fixed.controller.Q[{where}]': "), msg
