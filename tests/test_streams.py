"""The compiled per-path streams draw NumPy's numbers bit for bit."""

import numpy as np
import pytest

from fmu_hinf.analysis import compiled_streams
from fmu_hinf.core.errors import InputError
from fmu_hinf.analysis.noise import brownian_increments
from fmu_hinf.core.streams import BROWNIAN, DISTURBANCE, path_generator

pytestmark = pytest.mark.skipif(not compiled_streams.available(), reason="numba is not installed")

STEPS = np.r_[np.full(300, 0.01), np.full(7, 0.003), 0.0205]  # uneven steps: each column has its own scale


@pytest.mark.parametrize("seed", [0, 7, 2**32 - 1, 2**32 + 5, 2**70 + 3])
@pytest.mark.parametrize("antithetic", [False, True])
def test_compiled_increments_equal_numpys_per_path_generators(seed, antithetic):
    # first paths across 2**32 exercise a two-word spawn key; 2000 paths × 308 draws reach the ziggurat's
    # rare branches: the wedge test thousands of times, the tail (|x| > 3.65) hundreds
    for first_path in (3, 2**32 - 1000):
        compiled = brownian_increments(seed, STEPS, 2000, first_path=first_path, antithetic=antithetic, compiled=True)
        numpy = brownian_increments(seed, STEPS, 2000, first_path=first_path, antithetic=antithetic, compiled=False)
        assert np.array_equal(compiled, numpy)


def test_compiled_normals_of_every_purpose_equal_numpys():
    for purpose in (BROWNIAN, *DISTURBANCE.values()):
        compiled = compiled_streams.normals_times_scale(11, purpose, np.ones(500), 40, first_path=9)
        numpy = np.stack([path_generator(11, purpose, path).standard_normal(500) for path in range(9, 49)])
        assert np.array_equal(compiled, numpy)


def test_increments_fill_a_given_buffer_and_refuse_a_wrong_one():
    out = np.empty((100, STEPS.size))
    assert brownian_increments(2, STEPS, 100, out=out) is out
    assert np.array_equal(out, brownian_increments(2, STEPS, 100, compiled=False))
    with pytest.raises(InputError) as error:
        brownian_increments(2, STEPS, 100, out=np.empty((STEPS.size, 100)))
    assert error.value.field == "out"
