"""Issue 13: images in every common format (pillow; 16-bit colour TIFF
through libtiff) with the documented grey rule and the bounds of issue 10,
and flow in NumPy .npy / .npz (never through pickle)."""
import io
import os
import zipfile

import numpy as np
import pytest

from flowmotion import io as fio

PIL = pytest.importorskip("PIL")
from PIL import Image  # noqa: E402

H, W = 30, 40
RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, (H, W, 3)).astype(np.uint8)
GREY = RNG.integers(0, 256, (H, W)).astype(np.uint8)
GREY16 = RNG.integers(0, 65536, (H, W)).astype(np.uint16)
RGB16 = RNG.integers(0, 65536, (H, W, 3)).astype(np.uint16)


def _smooth(h=H, w=W):
    """A smooth colour picture (JPEG keeps it to a few grey levels)."""
    yy, xx = np.mgrid[0:h, 0:w]
    return np.stack([128 + 90 * np.sin(xx / 7.0), 128 + 90 * np.cos(yy / 5.0),
                     128 + 60 * np.sin((xx + yy) / 9.0)], axis=2).astype(np.uint8)


def bt601(rgb, maxval):
    rgb = rgb.astype(np.float64)
    return (0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]) * 255.0 / maxval


# ------------------------------------------------------------------ images
LOSSLESS = [
    ("rgb.bmp", RGB, {}), ("grey.bmp", GREY, {}),
    ("rgb.tif", RGB, {}), ("grey.tif", GREY, {}), ("grey16.tif", GREY16, {}),
    ("rgb.webp", RGB, {"lossless": True}), ("grey.jp2", GREY, {}), ("rgb.jp2", RGB, {}),
    ("rgb_lzw.tif", RGB, {"compression": "tiff_lzw"}),
]


@pytest.mark.parametrize("name,image,options", LOSSLESS, ids=[c[0] for c in LOSSLESS])
def test_lossless_formats_read_exactly(tmp_path, name, image, options):
    path = tmp_path / name
    Image.fromarray(image).save(path, **options)
    got = fio.read_image(path)
    assert got.dtype == image.dtype and got.shape == image.shape
    np.testing.assert_array_equal(got, image)
    assert fio.image_size(path) == (W, H)
    maxval = 65535 if image.dtype == np.uint16 else 255
    grey = fio.read_gray(path)
    expect = bt601(image, maxval) if image.ndim == 3 else image * (255.0 / maxval)
    # float32 of values up to 255: |error| <= 255 * 2^-23 per operation
    np.testing.assert_allclose(grey, expect, atol=1e-4, rtol=0)


def test_tiff_16_bit_colour_through_libtiff(tmp_path):
    """pillow reduces 16-bit RGB TIFF to 8 bits (the top byte); libtiff
    through imagecodecs keeps every bit."""
    import imagecodecs

    path = tmp_path / "rgb16.tif"
    path.write_bytes(imagecodecs.tiff_encode(RGB16))
    assert np.asarray(Image.open(path)).dtype == np.uint8  # pillow's own reading
    got = fio.read_image(path)
    assert got.dtype == np.uint16
    np.testing.assert_array_equal(got, RGB16)
    np.testing.assert_allclose(fio.read_gray(path), bt601(RGB16, 65535), atol=1e-4, rtol=0)
    rgba = np.concatenate([RGB16, np.full((H, W, 1), 7, np.uint16)], axis=2)
    path.write_bytes(imagecodecs.tiff_encode(rgba))
    np.testing.assert_array_equal(fio.read_image(path), rgba)
    np.testing.assert_allclose(fio.read_gray(path), bt601(RGB16, 65535), atol=1e-4, rtol=0)


def test_jpeg_and_colour_modes(tmp_path):
    smooth = _smooth()
    Image.fromarray(smooth).save(tmp_path / "a.jpg", quality=95)
    got = fio.read_image(tmp_path / "a.jpg")
    assert got.shape == (H, W, 3) and got.dtype == np.uint8
    # quality 95 on a smooth picture: a few levels (the codec's quantisation)
    assert np.abs(got.astype(int) - smooth).mean() < 3
    Image.fromarray(smooth).convert("L").save(tmp_path / "g.jpg", quality=95)
    assert fio.read_image(tmp_path / "g.jpg").shape == (H, W)
    # CMYK JPEG, palette GIF, 1-bit BMP, RGBA WebP: converted as documented
    Image.fromarray(smooth).convert("CMYK").save(tmp_path / "cmyk.jpg", quality=95)
    cmyk = fio.read_image(tmp_path / "cmyk.jpg")
    assert cmyk.shape == (H, W, 3) and np.abs(cmyk.astype(int) - smooth).mean() < 4
    Image.fromarray(GREY).convert("P").save(tmp_path / "p.gif")
    np.testing.assert_array_equal(fio.read_image(tmp_path / "p.gif"),
                                  np.repeat(GREY[:, :, None], 3, axis=2))
    Image.fromarray(GREY > 128).save(tmp_path / "b.bmp")
    np.testing.assert_array_equal(fio.read_image(tmp_path / "b.bmp"),
                                  np.where(GREY > 128, 255, 0))
    rgba = np.concatenate([RGB, RNG.integers(0, 256, (H, W, 1)).astype(np.uint8)], axis=2)
    Image.fromarray(rgba).save(tmp_path / "a.webp", lossless=True, exact=True)
    np.testing.assert_array_equal(fio.read_image(tmp_path / "a.webp"), rgba)
    # grey ignores alpha
    np.testing.assert_allclose(fio.read_gray(tmp_path / "a.webp"), bt601(RGB, 255), atol=1e-4)


def test_mask_from_other_formats(tmp_path):
    mask = GREY > 100
    Image.fromarray(mask).save(tmp_path / "m.tif")
    np.testing.assert_array_equal(fio.read_mask(tmp_path / "m.tif"), mask)
    Image.fromarray(np.where(mask, 255, 0).astype(np.uint8)).save(tmp_path / "m.bmp")
    np.testing.assert_array_equal(fio.read_mask(tmp_path / "m.bmp"), mask)


def test_exif_orientation_is_not_applied(tmp_path):
    """The pixels as stored (as the sensor's calibration expects)."""
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90 CW to display"
    Image.fromarray(_smooth()).save(tmp_path / "r.jpg", exif=exif, quality=95)
    assert fio.read_image(tmp_path / "r.jpg").shape == (H, W, 3)


def test_pillow_formats_check_the_pixel_limit_before_decoding(tmp_path, monkeypatch):
    Image.fromarray(RGB).save(tmp_path / "a.tif")
    Image.fromarray(_smooth()).save(tmp_path / "a.jpg")
    decoded = []
    real_load = Image.Image.load
    monkeypatch.setattr(Image.Image, "load", lambda self: decoded.append(1) or real_load(self))
    monkeypatch.setattr(fio, "MAX_PIXELS", W * H - 1)
    for name, what in (("a.tif", "TIFF"), ("a.jpg", "JPEG")):
        for fn in (fio.read_image, fio.read_gray, fio.image_size, fio.read_mask):
            with pytest.raises(fio.SizeLimitError,
                               match=f"the {what} header declares 40 x 30 = 1200 pixels, more "
                                     f"than the limit of 1199"):
                fn(tmp_path / name)
    assert decoded == []
    monkeypatch.setattr(fio, "MAX_PIXELS", None)
    # pillow's own decompression-bomb limit is reported the same way
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 500)
    with pytest.raises(fio.SizeLimitError, match="PIL.Image.MAX_IMAGE_PIXELS"):
        fio.read_image(tmp_path / "a.tif")


@pytest.mark.parametrize("cut", [200, 600])
def test_truncated_and_corrupt_images(tmp_path, cut):
    big = np.tile(_smooth(), (4, 4, 1))
    Image.fromarray(big).save(tmp_path / "a.jpg", quality=95)
    data = (tmp_path / "a.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[:cut])
    with pytest.raises(fio.FormatError, match="cut.jpg: corrupt or unsupported"):
        fio.read_image(tmp_path / "cut.jpg")
    Image.fromarray(big).save(tmp_path / "a.tif")
    data = (tmp_path / "a.tif").read_bytes()
    (tmp_path / "cut.tif").write_bytes(data[:cut])
    with pytest.raises(fio.FormatError, match="cut.tif: "):
        fio.read_image(tmp_path / "cut.tif")


def test_unknown_and_special_files(tmp_path):
    (tmp_path / "x.jpg").write_bytes(b"hello, not an image at all")
    with pytest.raises(fio.FormatError, match=r"not an image in a supported format: starts "
                                              r"with b'hello, n'; expected PNG, PGM/PPM, JPEG"):
        fio.read_image(tmp_path / "x.jpg")
    os.mkfifo(tmp_path / "fifo.jpg")
    with pytest.raises(fio.FormatError, match="FIFO"):
        fio.read_image(tmp_path / "fifo.jpg")
    with pytest.raises(fio.FormatError, match="character device"):
        fio.image_size("/dev/zero")


def test_32_bit_and_float_tiff_refused(tmp_path):
    Image.fromarray(np.ones((H, W), np.float32)).save(tmp_path / "f.tif")
    with pytest.raises(fio.FormatError, match="pillow mode 'F'"):
        fio.read_image(tmp_path / "f.tif")


def test_without_pillow(tmp_path, monkeypatch):
    Image.fromarray(RGB).save(tmp_path / "a.bmp")
    import sys

    monkeypatch.setitem(sys.modules, "PIL", None)
    with pytest.raises(fio.MissingDependencyError, match="pip install pillow"):
        fio.read_image(tmp_path / "a.bmp")


# ------------------------------------------------------------------ .npy / .npz
def _flow(h=12, w=10, seed=1):
    f = np.random.default_rng(seed).uniform(-30, 30, (h, w, 2)).astype(np.float32)
    f[3, 4] = np.nan
    return f


def test_npy_round_trip_and_dtypes(tmp_path):
    flow = _flow()
    fio.write_flow(tmp_path / "a.npy", flow)
    back = fio.read_flow(tmp_path / "a.npy")
    np.testing.assert_array_equal(back, flow)  # NaN in the same places
    # any real dtype, byte order and memory order
    for arr in (flow.astype(np.float64), flow.astype(">f4"), np.asfortranarray(flow),
                np.nan_to_num(flow).astype(np.int16), flow.astype(np.float16)):
        np.save(tmp_path / "b.npy", arr)
        got = fio.read_flow(tmp_path / "b.npy")
        assert got.dtype == np.float32 and got.shape == flow.shape
        np.testing.assert_array_equal(got, np.asarray(arr, dtype=np.float32))
    # unknown vectors: above 1e9 or infinite -> NaN, as in .flo
    odd = flow.copy()
    odd[0, 0, 0] = 1e10
    odd[1, 1, 1] = np.inf
    np.save(tmp_path / "c.npy", odd)
    got = fio.read_flow(tmp_path / "c.npy")
    assert np.isnan(got[0, 0]).all() and np.isnan(got[1, 1]).all()


def test_npz_single_several_and_compressed(tmp_path):
    flow = _flow()
    np.savez(tmp_path / "one.npz", flow)
    np.testing.assert_array_equal(fio.read_flow(tmp_path / "one.npz"), flow)
    np.savez_compressed(tmp_path / "many.npz", flow=flow, other=flow[:, :, :1], u=flow * 2)
    assert sorted(fio.npz_keys(tmp_path / "many.npz")) == ["flow", "other", "u"]
    with pytest.raises(fio.FormatError, match=r"holds 3 arrays \(flow, other, u\); choose one "
                                              r"with npz_key= \(the command line's --npz-key\)"):
        fio.read_flow(tmp_path / "many.npz")
    np.testing.assert_array_equal(fio.read_flow(tmp_path / "many.npz", npz_key="u"), flow * 2)
    with pytest.raises(fio.FormatError, match="has no array 'v'; it holds flow, other, u"):
        fio.read_flow(tmp_path / "many.npz", npz_key="v")
    with pytest.raises(fio.FormatError, match=r"'other' has shape \(12, 10, 1\); expected "
                                              r"\(H, W, 2\)"):
        fio.read_flow(tmp_path / "many.npz", npz_key="other")


def test_pickles_refused(tmp_path):
    obj = np.empty((2, 2, 2), dtype=object)
    obj[...] = 1.0
    np.save(tmp_path / "o.npy", obj, allow_pickle=True)
    with pytest.raises(fio.FormatError, match=r"holds Python objects \(dtype object\), which "
                                              r"only pickle can read: refused"):
        fio.read_flow(tmp_path / "o.npy")
    np.savez(tmp_path / "o.npz", flow=obj)
    with pytest.raises(fio.FormatError, match="holds Python objects"):
        fio.read_flow(tmp_path / "o.npz")


def test_npy_shapes_and_sizes(tmp_path):
    np.save(tmp_path / "chw.npy", np.zeros((2, 12, 10), np.float32))
    with pytest.raises(fio.FormatError, match=r"shape \(2, 12, 10\); expected \(H, W, 2\).*"
                                              r"looks like \(2, H, W\)"):
        fio.read_flow(tmp_path / "chw.npy")
    np.save(tmp_path / "c.npy", np.zeros((12, 10, 2), np.complex64))
    with pytest.raises(fio.FormatError, match="dtype complex64; expected real numbers"):
        fio.read_flow(tmp_path / "c.npy")
    fio.write_npy_flow(tmp_path / "a.npy", _flow())
    data = (tmp_path / "a.npy").read_bytes()
    (tmp_path / "cut.npy").write_bytes(data[:-5])
    with pytest.raises(fio.FormatError, match="size mismatch.*truncated"):
        fio.read_flow(tmp_path / "cut.npy")
    (tmp_path / "long.npy").write_bytes(data + b"xx")
    with pytest.raises(fio.FormatError, match="trailing bytes"):
        fio.read_flow(tmp_path / "long.npy")
    (tmp_path / "head.npy").write_bytes(data[:20])
    with pytest.raises(fio.FormatError, match="corrupt .npy header"):
        fio.read_flow(tmp_path / "head.npy")


def test_npy_header_checked_before_allocation(tmp_path, monkeypatch):
    """A header announcing 10^10 pixels is refused from its 128 bytes."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f4", "fortran_order": False,
                                               "shape": (100000, 100000, 2)})
    (tmp_path / "huge.npy").write_bytes(buf.getvalue())
    with pytest.raises(fio.SizeLimitError, match="10000000000 pixels"):
        fio.read_flow(tmp_path / "huge.npy")
    monkeypatch.setattr(fio, "MAX_PIXELS", 50)
    np.save(tmp_path / "a.npy", _flow())
    with pytest.raises(fio.SizeLimitError, match="120 pixels, more than the limit of 50"):
        fio.read_flow(tmp_path / "a.npy")


def test_npz_corrupt_member(tmp_path):
    flow = _flow(40, 50)
    np.savez_compressed(tmp_path / "a.npz", flow=flow)
    data = bytearray((tmp_path / "a.npz").read_bytes())
    # flip a byte inside the compressed member: inflation or the CRC fails
    with zipfile.ZipFile(tmp_path / "a.npz") as z:
        info = z.getinfo("flow.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0xFF
    (tmp_path / "bad.npz").write_bytes(bytes(data))
    with pytest.raises(fio.FormatError, match=r"bad.npz: corrupt .npz \(member 'flow'\)"):
        fio.read_flow(tmp_path / "bad.npz")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04" + bytes(50))
    with pytest.raises(fio.FormatError, match="corrupt .npz"):
        fio.read_flow(tmp_path / "junk.npz")
