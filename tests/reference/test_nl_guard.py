"""The NL-file route's guard says what it refuses, why and what to use instead."""
import pytest

from reference import FormulationError
from reference.ipopt_bridge import check_nl_safe
from tests.reference.test_bridge import _nl_bug_model


def test_the_refusal_names_the_expression_the_notes_and_the_other_route():
    with pytest.raises(FormulationError) as err:
        check_nl_safe(_nl_bug_model())
    assert str(err.value) == ("named Expression force holds a mutable Param or fixed Var: Pyomo's NL writer "
                              "silently drops its coefficient on reuse (IPOPT_NOTES.md); use IpoptSession instead")
