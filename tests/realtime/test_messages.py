"""The realtime package's refusals name the value and the choices."""
import re

import pytest

from realtime.backends import BACKENDS, make_backend


def test_an_unknown_qp_backend_names_itself_and_the_known_ones():
    with pytest.raises(ValueError, match=re.escape(f"unknown QP backend 'qpfast'; choose from {BACKENDS}")):
        make_backend("qpfast")
