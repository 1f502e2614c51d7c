import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from vsao_torch.testing import dense_voxels
from vsao_torch.voxel import bin_range_masks, depth_bins, pack_bins, popcount, unpack_voxels, voxelize_depth
from vsao_torch.voxel.pack import pack_bins_torch


@pytest.mark.parametrize("bins", [32, 64, 128, 256])
@pytest.mark.parametrize("thickness", [1, 3, 40, None])
def test_pack_roundtrip_matches_dense_oracle(bins, thickness):
    g = torch.Generator().manual_seed(bins)
    depth = torch.rand(3, 1, 9, 11, generator=g) * 4 + 1
    depth[0, 0, :2] = 0  # background
    depth[1, 0, 3, 3] = float("nan")
    v = voxelize_depth(depth, 1.0, 5.0, bins, thickness=thickness)
    assert v.dtype == torch.int32 and v.shape == (3, bins // 32, 9, 11)
    k = depth_bins(depth, 1.0, 5.0, bins)
    assert torch.equal(unpack_voxels(v), dense_voxels(k, bins, thickness))


def test_bin_31_is_the_sign_bit():
    near, far, bins = 0.0, 128.0, 128
    depth = torch.tensor([31.5, 63.5, 95.5, 127.5, 0.5]).view(1, 1, 1, 5)
    v = voxelize_depth(depth, near + 1e-9, far, bins)
    for px, word in enumerate([0, 1, 2, 3]):
        assert v[0, word, 0, px].item() == -2**31  # only bit 31: INT32_MIN
        assert unpack_voxels(v)[0, :, 0, px].nonzero().flatten().tolist() == [32 * word + 31]
    assert v[0, 0, 0, 4].item() == 1


def test_edges_of_the_range():
    depth = torch.tensor([1.0, 5.0, 0.999, 5.001, 3.0]).view(1, 1, 1, 5)
    k = depth_bins(depth, 1.0, 5.0, 128).flatten().tolist()
    assert k == [0, 127, -1, -1, 64]  # near -> first bin, far -> last, outside -> none


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-2**31, 2**31 - 1), min_size=1, max_size=64))
def test_popcount_matches_python(values):
    w = torch.tensor(values, dtype=torch.int32)
    assert popcount(w).tolist() == [bin(x & 0xFFFFFFFF).count("1") for x in values]


def test_popcount_all_set_and_empty_words():
    w = torch.tensor([-1, 0, -2**31, 2**31 - 1], dtype=torch.int32)
    assert popcount(w).tolist() == [32, 0, 1, 31]


@settings(max_examples=200, deadline=None)
@given(st.integers(-40, 300), st.integers(-40, 300), st.sampled_from([32, 64, 128, 256]))
def test_bin_range_masks_match_bit_arithmetic(lo, hi, bins):
    m = bin_range_masks(torch.tensor([lo]), torch.tensor([hi]), bins)[0]
    want = sum(1 << b for b in range(max(lo, 0), min(hi, bins - 1) + 1))
    got = sum((int(x) & 0xFFFFFFFF) << (32 * i) for i, x in enumerate(m.tolist()))
    assert got == want


def test_shift_right_of_negative_words_is_masked():
    # torch's >> on int32 is arithmetic: -2**31 >> 16 fills with ones. The
    # popcount must mask after shifting, or INT32_MIN would count 17 bits.
    w = torch.tensor([-2**31], dtype=torch.int32)
    assert (w >> 16).item() == -(2**15)
    assert popcount(w).item() == 1


@pytest.mark.parametrize("bad", [0, 31, 100, 127.0, True])
def test_bins_must_be_multiple_of_32(bad):
    with pytest.raises(ValueError, match="bins"):
        voxelize_depth(torch.ones(1, 1, 2, 2), 0.5, 2.0, bad)


def test_bad_depth_shape_names_argument():
    with pytest.raises(ValueError, match=r"`depth` must have shape \(B, 1, H, W\), got \(2, 2\)"):
        voxelize_depth(torch.ones(2, 2), 0.5, 2.0)
    with pytest.raises(ValueError, match="near"):
        voxelize_depth(torch.ones(1, 1, 2, 2), 3.0, 2.0)


@pytest.mark.parametrize("pack", [pack_bins, pack_bins_torch], ids=["dispatch", "torch"])
@pytest.mark.parametrize("bins", [32, 96, 128, 1024])
@pytest.mark.parametrize("thickness", [1, 31, 32, 33, 2000, None])
def test_pack_bins_paths_match_dense_oracle(pack, bins, thickness):
    """The packing kernel (CPU dispatch) and the torch spec against the dense form, at word edges."""
    g = torch.Generator().manual_seed(bins + (thickness or 0))
    k = torch.randint(-1, bins, (2, 1, 13, 7), generator=g)
    k[0, 0, 0, :4] = torch.tensor([0, 31, 32, bins - 1])
    v = pack(k, bins, thickness)
    assert v.dtype == torch.int32 and v.shape == (2, bins // 32, 13, 7) and v.is_contiguous()
    assert torch.equal(unpack_voxels(v), dense_voxels(k, bins, thickness))
