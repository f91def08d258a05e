import pytest

from tests.io.helpers import make_sequence


@pytest.fixture
def seq():
    return make_sequence()
