import pytest

import vehicle as V


@pytest.fixture(scope="session")
def ev():
    return V.load_vehicle("general_ev")


@pytest.fixture(scope="session")
def dallara():
    return V.load_vehicle("dallara_av21")
