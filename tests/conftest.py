import numpy as np
import pytest

from crest.mechanics import Rod


@pytest.fixture(scope="session")
def rod200():
    """The dissertation's 200 mm, 1.4 mm ASTM A228 spring-steel rod (section 3.2.1)."""
    return Rod.circular(L=0.2, diameter=1.4e-3, E=207e9, G=79e9)


@pytest.fixture(scope="session")
def rod300():
    return Rod.circular(L=0.3, diameter=1.4e-3, E=207e9, G=79e9)


@pytest.fixture(scope="session")
def unit_rod():
    """L = 1 m, EI = 1 N m^2 (Figs. 3.2, 3.5, 3.6), nearly inextensible and unshearable."""
    r = (4 / (np.pi * 1e10)) ** 0.25  # I = 1e-10 m^4 with E = 1e10 Pa
    return Rod.circular(L=1.0, diameter=2 * r, E=1e10, G=1e10 / 2.6)
