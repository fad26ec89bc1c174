import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def head():
    import pkmerror as pe

    return pe.load_mechanism("2pru-1prs")


@pytest.fixture(scope="session")
def head3():
    import pkmerror as pe

    return pe.load_mechanism("3prs")


@pytest.fixture
def rng():
    return np.random.default_rng(8380)
