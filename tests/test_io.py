"""Readers and writers of vsao_torch.io: round trips within each format's
quantisation, the exact samples and bytes of the 16-bit RGB normals PNG, and
errors that name the file."""
import numpy as np
import png
import pytest
import torch
from PIL import Image

from vsao_torch.io import PNG_DEPTH_SCALE, read_ao, read_depth, read_normals, write_ao, write_depth, write_normals

# float32 rounding of a quantised value read back (v / full * 2 - 1 and friends)
F32 = 1e-6


def _unit_normals(h=37, w=53, seed=0):
    n = np.random.default_rng(seed).normal(size=(h, w, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[0, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, 1]]  # the ends of the range
    return n.astype(np.float32)


def _depth(h=29, w=41, seed=1):
    d = np.random.default_rng(seed).uniform(0.2, 60.0, size=(h, w)).astype(np.float32)
    d[0, :4] = [0, -1, np.nan, np.inf]  # background, every spelling of it
    return d


def _write_exr(path, channels):
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, channels).write(str(path))


def test_normals_png_is_16bit_rgb_of_the_conventions_formula(tmp_path):
    n = _unit_normals()
    write_normals(tmp_path / "n.png", n)
    # pypng's generic (row by row) decoder as the oracle for what the file holds
    w, h, flat, info = png.Reader(filename=str(tmp_path / "n.png")).read_flat()
    assert (w, h, info["bitdepth"], info["planes"], info["greyscale"], info["alpha"]) == (53, 37, 16, 3, False, False)
    expected = np.round(np.clip(n.astype(np.float64) * 0.5 + 0.5, 0, 1) * 65535).astype(np.uint16)
    assert np.array_equal(np.asarray(flat, np.uint16).reshape(h, w, 3), expected)
    assert expected[0, 0, 0] == 65535 and expected[0, 1, 1] == 0


def test_normals_round_trip_png_within_half_a_step_and_npy_exactly(tmp_path):
    n = _unit_normals()
    write_normals(tmp_path / "n.png", n)
    back = read_normals(tmp_path / "n.png")
    assert back.dtype == np.float32 and back.shape == n.shape
    # a 16-bit step is 2 / 65535 in normal units; rounding is off by at most half of it
    assert np.abs(back - n).max() <= 1 / 65535 + F32
    write_normals(tmp_path / "n.npy", n)
    assert np.array_equal(read_normals(tmp_path / "n.npy"), n)


def test_normals_png_bytes_are_deterministic_and_layout_independent(tmp_path):
    n = _unit_normals(64, 48, seed=3)
    write_normals(tmp_path / "a.png", n)
    write_normals(tmp_path / "b.png", n)
    write_normals(tmp_path / "c.png", torch.from_numpy(n).permute(2, 0, 1)[None])  # (1, 3, H, W), as a GBuffer holds
    a = (tmp_path / "a.png").read_bytes()
    assert a == (tmp_path / "b.png").read_bytes() == (tmp_path / "c.png").read_bytes()
    # non-finite components are written as 0 (code 32768), not as whatever a cast of NaN gives
    n[5, 5] = [np.nan, np.inf, -np.inf]
    write_normals(tmp_path / "d.png", n)
    assert (read_normals(tmp_path / "d.png")[5, 5] == 32768 / 65535 * 2 - 1).all()


def test_normals_8bit_rgb_png_reads_as_code_over_255(tmp_path):
    codes = np.random.default_rng(4).integers(0, 256, size=(9, 11, 3), dtype=np.uint8)
    Image.fromarray(codes, "RGB").save(tmp_path / "n8.png")  # another tool's file: Pillow filters its rows
    back = read_normals(tmp_path / "n8.png")
    assert np.allclose(back, codes / 255.0 * 2 - 1, atol=F32)


@pytest.mark.parametrize("ext", [".npy", ".exr"])
def test_depth_round_trip_float_formats_exactly(tmp_path, ext):
    d = _depth()
    write_depth(tmp_path / f"d{ext}", d)
    back = read_depth(tmp_path / f"d{ext}")
    assert back.dtype == np.float32 and back.shape == d.shape
    assert np.array_equal(back, np.where(np.isfinite(d) & (d > 0), d, 0))


def test_depth_round_trip_png_within_half_a_millimetre(tmp_path):
    d = _depth()
    write_depth(tmp_path / "d.png", d, png_mm=True)
    back = read_depth(tmp_path / "d.png")
    fg = np.isfinite(d) & (d > 0)
    assert (back[~fg] == 0).all()
    assert np.abs(back[fg] - d[fg]).max() <= 0.5 / PNG_DEPTH_SCALE + F32 * 60
    # depth_scale=1 gives the stored millimetres themselves
    assert np.array_equal(read_depth(tmp_path / "d.png", depth_scale=1), np.round(back * 1000))


def test_depth_from_dataset_like_files(tmp_path):
    mm = np.random.default_rng(5).integers(0, 65536, size=(12, 10), dtype=np.uint16)
    mm[3, 3] = 0  # a sensor hole
    Image.fromarray(mm).save(tmp_path / "mm.png")
    d = read_depth(tmp_path / "mm.png")
    assert np.allclose(d, mm / 1000.0, rtol=1e-7) and d[3, 3] == 0
    assert np.allclose(read_depth(tmp_path / "mm.png", depth_scale=5000), mm / 5000.0, rtol=1e-7)  # TUM's scale
    eight = (mm % 256).astype(np.uint8)
    Image.fromarray(eight).save(tmp_path / "d8.png")
    assert np.allclose(read_depth(tmp_path / "d8.png", depth_scale=100), eight / 100.0, rtol=1e-7)
    np.save(tmp_path / "mm.npy", mm)  # integer millimetres in an npy
    assert np.allclose(read_depth(tmp_path / "mm.npy", depth_scale=1000), mm / 1000.0, rtol=1e-7)
    z = np.random.default_rng(6).uniform(1, 5, size=(6, 7)).astype(np.float32)
    _write_exr(tmp_path / "z.exr", {"Z": z, "A": np.ones_like(z)})
    assert np.array_equal(read_depth(tmp_path / "z.exr"), z)
    _write_exr(tmp_path / "layer.exr", {"ViewLayer.Depth.Z": z.astype(np.float16)})
    assert np.array_equal(read_depth(tmp_path / "layer.exr"), z.astype(np.float16).astype(np.float32))


def test_ao_reads_8bit_png_and_its_own_formats(tmp_path):
    ao = np.random.default_rng(7).random((8, 9)).astype(np.float32)
    for ext, tol in ((".png", 0.5 / 65535 + F32), (".npy", 0), (".exr", 0)):
        write_ao(tmp_path / f"a{ext}", ao)
        assert np.abs(read_ao(tmp_path / f"a{ext}") - ao).max() <= tol
    codes = np.arange(72, dtype=np.uint8).reshape(8, 9)
    Image.fromarray(codes).save(tmp_path / "a8.png")
    assert np.allclose(read_ao(tmp_path / "a8.png"), codes / 255.0, atol=F32)


def test_read_errors_name_the_file_and_what_was_expected(tmp_path):
    missing = tmp_path / "none.png"
    with pytest.raises(FileNotFoundError, match=f"depth file {missing}: no such file"):
        read_depth(missing)
    with pytest.raises(ValueError, match=r"depth file .*d\.tif: unsupported extension \.tif; expected one of"):
        read_depth(tmp_path / "d.tif")
    Image.fromarray(np.zeros((4, 4, 3), np.uint8), "RGB").save(tmp_path / "rgb.png")
    with pytest.raises(ValueError, match=r"rgb\.png: expected a single-channel .* got mode RGB with 3 channel"):
        read_depth(tmp_path / "rgb.png")
    np.save(tmp_path / "d3.npy", np.zeros((2, 4, 4), np.float32))
    with pytest.raises(ValueError, match=r"d3\.npy: expected one single-channel image of shape \(H, W\), got shape"):
        read_depth(tmp_path / "d3.npy")
    np.save(tmp_path / "b.npy", np.zeros((4, 4), bool))
    with pytest.raises(ValueError, match=r"b\.npy: expected a real numeric array, got dtype bool"):
        read_depth(tmp_path / "b.npy")
    z = np.ones((3, 3), np.float32)
    _write_exr(tmp_path / "rgb.exr", {"R": z, "G": z, "B": z, "A": z})
    with pytest.raises(ValueError, match=r"rgb\.exr: its only channel, RGBA, holds 4 values a pixel"):
        read_depth(tmp_path / "rgb.exr")
    _write_exr(tmp_path / "two.exr", {"albedo": z, "mask": z})
    with pytest.raises(ValueError, match=r"two\.exr: 2 channels \(albedo, mask\) and none named Y or Z or depth"):
        read_depth(tmp_path / "two.exr")
    _write_exr(tmp_path / "layers.exr", {"a.Z": z, "b.Z": z})
    with pytest.raises(ValueError, match=r"layers\.exr: several channels could be the depth: a\.Z, b\.Z"):
        read_depth(tmp_path / "layers.exr")
    for bad in (0, -1, float("nan"), "1000"):
        with pytest.raises(ValueError, match="depth_scale"):
            read_depth(tmp_path / "d3.npy", depth_scale=bad)
    np.save(tmp_path / "n.npy", np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match=r"n\.npy: expected an array of shape \(H, W, 3\)"):
        read_normals(tmp_path / "n.npy")
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "gray.png")
    with pytest.raises(ValueError, match=r"gray\.png: expected an 8- or 16-bit RGB PNG, got a 8-bit 1-channel PNG"):
        read_normals(tmp_path / "gray.png")
    Image.fromarray(np.zeros((4, 4), np.uint8)).convert("P").save(tmp_path / "pal.png")
    with pytest.raises(ValueError, match=r"pal\.png: expected an 8- or 16-bit RGB PNG, got a 8-bit palette PNG"):
        read_normals(tmp_path / "pal.png")
    with pytest.raises(FileNotFoundError, match="normals file"):
        read_normals(tmp_path / "none.npy")


@pytest.mark.parametrize("reader, name", [(read_depth, "d.png"), (read_depth, "d.npy"), (read_depth, "d.exr"),
                                          (read_normals, "n.png"), (read_normals, "n.npy"), (read_ao, "a.png")])
def test_corrupt_and_truncated_files_are_one_value_error(tmp_path, reader, name):
    path = tmp_path / name
    path.write_bytes(b"not an image at all" * 20)
    with pytest.raises(ValueError, match=f"file {path}: not a readable (PNG|NPY|OpenEXR) file"):
        reader(path)
    # a real file cut in half: the header parses, the pixel data ends early
    good = tmp_path / ("good" + path.suffix)
    if reader is read_normals:
        write_normals(good, _unit_normals())
    else:
        write_depth(good, _depth(), png_mm=True)
    path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match=f"file {path}: not a readable"):
        reader(path)
