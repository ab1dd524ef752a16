"""flat_nonzero against torch.nonzero: any dtype, odd lengths, views at odd offsets, bit masks."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from budget import examples
from wirenet.ops._sparse import flat_nonzero


def _reference_torch_nonzero(flat: torch.Tensor, bits=None) -> torch.Tensor:
    hit = flat != 0 if bits is None else (flat & bits) != 0
    return torch.nonzero(hit, as_tuple=True)[0]


@settings(max_examples=examples(40), deadline=None)
@given(length=st.integers(0, 300), density=st.sampled_from([0.0, 0.01, 0.3, 1.0]),
       dtype=st.sampled_from([torch.bool, torch.uint8, torch.int16, torch.int32, torch.int64, torch.float32,
                              torch.float64]),
       offset=st.integers(0, 3), seed=st.integers(0, 2**32 - 1))
def test_nonzero_elements_in_order(length, density, dtype, offset, seed):
    """With -0.0 and NaN among the floats (a word of non-zero bits may hold only zeros)."""
    rng = np.random.default_rng(seed)
    values = (rng.random(offset + length) < density) * rng.choice([1.0, 255.0, -3.0, np.nan], offset + length)
    if dtype.is_floating_point:
        values[rng.random(values.shape) < 0.2] = -0.0
    else:
        values = np.nan_to_num(values, nan=7.0)
    flat = torch.from_numpy(values).to(dtype)[offset:]
    assert torch.equal(flat_nonzero(flat), _reference_torch_nonzero(flat))


@settings(max_examples=examples(40), deadline=None)
@given(length=st.integers(0, 300), bits=st.sampled_from([1, 64, 96, 255]), dtype=st.sampled_from(
       [torch.uint8, torch.int16, torch.int32]), offset=st.integers(0, 3), seed=st.integers(0, 2**32 - 1))
def test_elements_with_a_bit_set(length, bits, dtype, offset, seed):
    rng = np.random.default_rng(seed)
    values = rng.integers(0, 128, offset + length) * (rng.random(offset + length) < 0.3)
    flat = torch.from_numpy(values).to(dtype)[offset:]
    assert torch.equal(flat_nonzero(flat, bits=bits), _reference_torch_nonzero(flat, bits))


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="1-D"):
        flat_nonzero(torch.zeros(2, 2))
    with pytest.raises(TypeError, match="bits"):
        flat_nonzero(torch.zeros(4), bits=1)
