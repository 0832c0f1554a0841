"""flowmotion.io: .flo, PGM/PPM, PNG (imagecodecs / libpng, checked against
hand-assembled files and pillow), KITTI flow PNG; round trips, the Yosemite
files, and corrupt or truncated files, each of which must raise FormatError
naming the file and the problem."""
import struct
import sys
import zlib

import numpy as np
import pytest

from flowmotion import io as fio
from conftest import YOSEMITE
import pngmaker as pm


def _flow(rng, h=13, w=17, scale=30.0):
    return (rng.standard_normal((h, w, 2)) * scale).astype(np.float32)


def _raises_format(path, *words):
    """Context: FormatError whose message names the file and every word."""
    class _Ctx:
        def __enter__(self):
            self.cm = pytest.raises(fio.FormatError)
            self.info = self.cm.__enter__()
            return self.info

        def __exit__(self, *exc):
            handled = self.cm.__exit__(*exc)
            msg = str(self.info.value)
            assert str(path) in msg, msg
            for word in words:
                assert word in msg, f"{word!r} not in {msg!r}"
            assert isinstance(self.info.value, ValueError)
            return handled
    return _Ctx()


# ---------------------------------------------------------------- .flo
def test_flo_round_trip_and_layout(tmp_path, rng):
    flow = _flow(rng)
    flow[2, 3] = np.nan           # invalid input -> unknown marker
    flow[4, 5, 1] = 3e9           # one component above 1e9 -> whole vector unknown
    flow[6, 7, 0] = np.inf
    path = tmp_path / "f.flo"
    fio.write_flo(path, flow)
    raw = path.read_bytes()
    assert raw[:4] == b"PIEH"
    assert struct.unpack("<fii", raw[:12]) == (202021.25, 17, 13)
    assert len(raw) == 12 + 8 * 13 * 17
    stored = np.frombuffer(raw, "<f4", offset=12).reshape(13, 17, 2)
    assert np.all(stored[2, 3] == 1e10) and np.all(stored[4, 5] == 1e10)
    back = fio.read_flo(str(path))          # str works as well as Path
    assert back.dtype == np.float32 and back.shape == (13, 17, 2)
    bad = ~fio.flow_valid(flow)
    assert bad.sum() == 3
    assert np.all(np.isnan(back[bad]))      # both components NaN
    np.testing.assert_array_equal(back[~bad], flow[~bad])


def test_flo_valid_argument_and_foreign_unknown_values(tmp_path, rng):
    flow = _flow(rng, 5, 6)
    valid = np.ones((5, 6), bool)
    valid[0, :] = False
    fio.write_flo(tmp_path / "v.flo", flow, valid=valid)
    back = fio.read_flo(tmp_path / "v.flo")
    assert np.isnan(back[0]).all() and not np.isnan(back[1:]).any()
    # a file written by other software with 1.5e9 as its unknown marker
    raw = struct.pack("<fii", 202021.25, 2, 1) + np.array([1, 2, 1.5e9, -4], "<f4").tobytes()
    (tmp_path / "o.flo").write_bytes(raw)
    back = fio.read_flo(tmp_path / "o.flo")
    np.testing.assert_array_equal(back[0, 0], [1, 2])
    assert np.isnan(back[0, 1]).all()


def test_flo_big_endian_is_recognised(tmp_path, rng):
    flow = _flow(rng, 4, 3)
    raw = struct.pack(">fii", 202021.25, 3, 4) + flow.astype(">f4").tobytes()
    (tmp_path / "be.flo").write_bytes(raw)
    np.testing.assert_array_equal(fio.read_flo(tmp_path / "be.flo"), flow)


def test_flo_write_rejects_bad_arrays(tmp_path):
    with pytest.raises(ValueError, match="shape"):
        fio.write_flo(tmp_path / "x.flo", np.zeros((4, 5, 3), np.float32))
    with pytest.raises(ValueError, match="shape"):
        fio.write_flo(tmp_path / "x.flo", np.zeros((4, 5), np.float32))
    with pytest.raises(TypeError, match="dtype"):
        fio.write_flo(tmp_path / "x.flo", np.zeros((4, 5, 2), np.complex64))
    with pytest.raises(ValueError, match="valid"):
        fio.write_flo(tmp_path / "x.flo", np.zeros((4, 5, 2)), valid=np.ones((5, 4), bool))
    with pytest.raises(TypeError, match="path"):
        fio.write_flo(12.5, np.zeros((4, 5, 2)))


def _good_flo(tmp_path, rng):
    path = tmp_path / "good.flo"
    fio.write_flo(path, _flow(rng, 6, 7))
    return path.read_bytes()


def test_flo_bad_tag(tmp_path, rng):
    raw = bytearray(_good_flo(tmp_path, rng))
    raw[:4] = b"PIEX"
    path = tmp_path / "badtag.flo"
    path.write_bytes(bytes(raw))
    with _raises_format(path, "tag", "not a Middlebury .flo"):
        fio.read_flo(path)


def test_flo_truncated_data(tmp_path, rng):
    raw = _good_flo(tmp_path, rng)
    path = tmp_path / "trunc.flo"
    path.write_bytes(raw[:-5])
    with _raises_format(path, "size mismatch", "truncated", "7x6"):
        fio.read_flo(path)


def test_flo_size_mismatch_trailing_bytes(tmp_path, rng):
    path = tmp_path / "long.flo"
    path.write_bytes(_good_flo(tmp_path, rng) + b"\0" * 8)
    with _raises_format(path, "size mismatch", "trailing"):
        fio.read_flo(path)


def test_flo_header_says_huge_image(tmp_path):
    path = tmp_path / "huge.flo"
    path.write_bytes(struct.pack("<fii", 202021.25, 100000, 100000) + b"\0" * 64)
    with _raises_format(path, "size mismatch", "80000000012"):
        fio.read_flo(path)


@pytest.mark.parametrize("w,h", [(0, 5), (5, -1)])
def test_flo_bad_dimensions(tmp_path, w, h):
    path = tmp_path / "dims.flo"
    path.write_bytes(struct.pack("<fii", 202021.25, w, h))
    with _raises_format(path, "width", "positive"):
        fio.read_flo(path)


def test_flo_too_short(tmp_path):
    path = tmp_path / "short.flo"
    path.write_bytes(b"PIEH\x03")
    with _raises_format(path, "too short"):
        fio.read_flo(path)


def test_missing_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        fio.read_flo(tmp_path / "absent.flo")
    with pytest.raises(FileNotFoundError):
        fio.read_image(tmp_path / "absent.pgm")


# ---------------------------------------------------------------- Yosemite
def test_yosemite_files(yosemite):
    flow_ref, mask_ref, _ = yosemite
    flow = fio.read_flo(YOSEMITE / "yos9_gt_new_correct_yos_sky2.flo")
    assert flow.shape == (252, 316, 2)
    np.testing.assert_array_equal(flow, flow_ref)     # no unknown vectors in this file
    mask = fio.read_mask(str(YOSEMITE / "yos9_ground_mask.pgm"))
    assert mask.dtype == np.bool_
    np.testing.assert_array_equal(mask, mask_ref)
    assert mask.sum() == 58911                         # as the data README says
    frame = fio.read_pnm(YOSEMITE / "frames" / "yos09.pgm")
    assert frame.shape == (252, 316) and frame.dtype == np.uint8
    gray = fio.read_gray(YOSEMITE / "frames" / "yos09.pgm")
    np.testing.assert_array_equal(gray, frame.astype(np.float32))


def test_yosemite_round_trip(yosemite, tmp_path):
    flow, mask, _ = yosemite
    fio.write_flo(tmp_path / "y.flo", flow)
    assert (tmp_path / "y.flo").read_bytes() == \
        (YOSEMITE / "yos9_gt_new_correct_yos_sky2.flo").read_bytes()
    fio.write_pnm(tmp_path / "m.pgm", mask)
    assert (tmp_path / "m.pgm").read_bytes() == (YOSEMITE / "yos9_ground_mask.pgm").read_bytes()


# ---------------------------------------------------------------- PGM / PPM
@pytest.mark.parametrize("shape", [(9, 11), (9, 11, 3)])
@pytest.mark.parametrize("dtype,maxval", [(np.uint8, None), (np.uint8, 200), (np.uint16, None),
                                          (np.uint16, 1000), (np.uint16, 300)])
def test_pnm_round_trip(tmp_path, rng, shape, dtype, maxval):
    top = maxval if maxval is not None else np.iinfo(dtype).max
    img = rng.integers(0, top + 1, shape).astype(dtype)
    path = tmp_path / ("i.pgm" if len(shape) == 2 else "i.ppm")
    fio.write_pnm(path, img, maxval=maxval)
    raw = path.read_bytes()
    assert raw.startswith(b"P5\n" if len(shape) == 2 else b"P6\n")
    back, mv = fio.read_pnm(path, return_maxval=True)
    assert mv == top
    assert back.dtype == (np.uint8 if top < 256 else np.uint16)
    np.testing.assert_array_equal(back, img)
    np.testing.assert_array_equal(fio.read_image(path), img)
    if top >= 256:   # two bytes per sample, most significant first
        body = raw[-img.size * 2:]
        assert struct.unpack(">H", body[:2])[0] == img.flat[0]


def test_pnm_bool_and_wide_integers(tmp_path):
    mask = np.zeros((3, 4), bool)
    mask[1, 2] = True
    fio.write_pnm(tmp_path / "m.pgm", mask)
    assert fio.read_pnm(tmp_path / "m.pgm")[1, 2] == 255
    np.testing.assert_array_equal(fio.read_mask(tmp_path / "m.pgm"), mask)
    fio.write_pnm(tmp_path / "w.pgm", np.array([[0, 70, 300]], np.int64))
    back, mv = fio.read_pnm(tmp_path / "w.pgm", return_maxval=True)
    assert mv == 65535 and back.tolist() == [[0, 70, 300]]
    # a 0/1 mask with maxval 1
    fio.write_pnm(tmp_path / "b.pgm", np.array([[0, 1, 1]], np.uint8), maxval=1)
    assert fio.read_mask(tmp_path / "b.pgm").tolist() == [[False, True, True]]


def test_pnm_write_rejects(tmp_path):
    with pytest.raises(TypeError, match="uint8"):
        fio.write_pnm(tmp_path / "f.pgm", np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="0..65535"):
        fio.write_pnm(tmp_path / "f.pgm", np.array([[-1, 2]]))
    with pytest.raises(ValueError, match="exceeds maxval"):
        fio.write_pnm(tmp_path / "f.pgm", np.array([[10, 200]], np.uint8), maxval=100)
    with pytest.raises(ValueError, match="shape"):
        fio.write_pnm(tmp_path / "f.pgm", np.zeros((3, 3, 4), np.uint8))


def test_pnm_header_comments_and_whitespace(tmp_path):
    body = bytes(range(6))
    raw = (b"P5 # a comment right after the magic\n#another\n 3\t# width\r\n2\n"
           b"# before maxval\n255#comment ending the header\n" + body)
    path = tmp_path / "c.pgm"
    path.write_bytes(raw)
    np.testing.assert_array_equal(fio.read_pnm(path), np.arange(6).reshape(2, 3))
    # samples may begin with a whitespace byte value: exactly one separator is consumed
    path.write_bytes(b"P5\n2 1\n255\n" + b"\n\x07")
    assert fio.read_pnm(path).tolist() == [[10, 7]]
    # several images in one file: the first is read
    path.write_bytes(b"P5 1 1 255 \x05P5 1 1 255 \x06")
    assert fio.read_pnm(path).tolist() == [[5]]


@pytest.mark.parametrize("raw,words", [
    (b"GIF89a....", ["not a PGM/PPM"]),
    (b"P2\n2 2\n255\n1 2 3 4\n", ["ASCII PGM", "P5"]),
    (b"P7\nWIDTH 1\n", ["PAM"]),
    (b"P5\n3x2\n255\n......", ["width", "decimal"]),
    (b"P5\n3 two\n255\n......", ["height", "decimal"]),
    (b"P5\n3 2\n0\n......", ["maxval 0"]),
    (b"P5\n3 2\n70000\n" + b"\0" * 24, ["maxval 70000"]),
    (b"P5\n0 2\n255\n", ["width 0"]),
    (b"P5\n3 2", ["ends before the maxval"]),
    (b"P5\n3 2\n255", ["no pixel data"]),
    (b"P5\n3 2 # comment to the end", ["ends before the maxval"]),
    (b"P5\n3 2\n255\n\x01\x02\x03", ["truncated", "6 bytes", "only 3"]),
    (b"P6\n3 2\n65535\n" + b"\0" * 35, ["truncated", "36 bytes", "only 35"]),
    (b"P5\n2 1\n100\n\x05\x65", ["sample value 101 exceeds maxval 100"]),
])
def test_pnm_bad_files(tmp_path, raw, words):
    path = tmp_path / "bad.pgm"
    path.write_bytes(raw)
    with _raises_format(path, *words):
        fio.read_pnm(path)


# ---------------------------------------------------------------- PNG
PNG_SHAPES = [(6, 7), (6, 7, 2), (6, 7, 3), (6, 7, 4), (1, 1), (1, 9, 3), (9, 1, 4)]


@pytest.mark.parametrize("shape", PNG_SHAPES)
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("interlace", [0, 1])
@pytest.mark.parametrize("filter_type", [0, 1])
def test_png_reads_hand_assembled_files(tmp_path, rng, shape, dtype, interlace, filter_type):
    """Every colour type at 8 and 16 bits, plain and Adam7-interlaced, from
    bytes built by tests/python/pngmaker.py (not by the library that reads)."""
    img = rng.integers(0, np.iinfo(dtype).max + 1, shape).astype(dtype)
    path = tmp_path / "hand.png"
    path.write_bytes(pm.png(img, interlace=interlace, filter_type=filter_type, idat_pieces=2))
    back = fio.read_png(path)
    assert back.dtype == dtype
    np.testing.assert_array_equal(back, img)
    np.testing.assert_array_equal(fio.read_image(path), img)


@pytest.mark.parametrize("shape", PNG_SHAPES)
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_png_write_layout_and_round_trip(tmp_path, rng, shape, dtype):
    """write_png keeps 16 bits in every colour type (KITTI needs RGB16): the
    IHDR says so, the inflated rows hold the samples big-endian, and read_png
    gives the array back."""
    img = rng.integers(0, np.iinfo(dtype).max + 1, shape).astype(dtype)
    path = tmp_path / "w.png"
    fio.write_png(path, img)
    raw = path.read_bytes()
    samples = img.shape[2] if img.ndim == 3 else 1
    width, height, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", raw[16:29])
    assert (width, height, depth, ctype, interlace) == (
        shape[1], shape[0], 8 * img.itemsize, pm.CTYPE[samples], 0)
    back = fio.read_png(path)
    assert back.dtype == dtype
    np.testing.assert_array_equal(back, img)


def test_png_filters_of_libpng_and_pillow(tmp_path, rng):
    """Files whose rows use the Up, Average and Paeth filters (libpng's
    choice per row; pillow's optimize): read back exactly; pillow, an
    independent decoder, reads our 16-bit grey as we wrote it."""
    Image = pytest.importorskip("PIL.Image")
    import imagecodecs

    yy, xx = np.mgrid[0:48, 0:64]
    img = np.stack([(xx * 4) % 256, (yy * 5) % 256, (xx * yy) % 256], axis=2)
    img = (img + rng.integers(0, 3, img.shape)).astype(np.uint8)
    img[:, 32:] = rng.integers(0, 256, (48, 32, 3))
    path = tmp_path / "p.png"
    Image.fromarray(img).save(path, optimize=True)
    np.testing.assert_array_equal(fio.read_png(path), img)
    img16 = (img.astype(np.uint16) * 257 + rng.integers(0, 200, img.shape)).astype(np.uint16)
    for name in ("UP", "AVG", "PAETH", "ALL"):
        f = getattr(imagecodecs.PNG.FILTER, name)
        path.write_bytes(imagecodecs.png_encode(img16, filter=f))
        np.testing.assert_array_equal(fio.read_png(path), img16)
    g16 = rng.integers(0, 65536, (9, 10)).astype(np.uint16)
    fio.write_png(tmp_path / "g16.png", g16)
    with Image.open(tmp_path / "g16.png") as im:
        np.testing.assert_array_equal(np.array(im).astype(np.uint16), g16)


def test_png_low_bit_depths_palette_and_transparency(tmp_path):
    """1/2/4-bit grey scaled to 0..255, palette to RGB, tRNS to alpha."""
    Image = pytest.importorskip("PIL.Image")
    im = Image.new("P", (4, 3))
    im.putpalette([0, 0, 0, 255, 128, 7] + [0] * 762)
    im.putpixel((1, 2), 1)
    im.save(tmp_path / "pal.png")
    rgb = fio.read_png(tmp_path / "pal.png")
    assert rgb.shape == (3, 4, 3)
    assert rgb[2, 1].tolist() == [255, 128, 7] and rgb[0, 0].tolist() == [0, 0, 0]
    # 2-bit grey: values 0..3 packed four to a byte, MSB first -> 0, 85, 170, 255
    row = bytes([0b00011011])
    path = tmp_path / "g2.png"
    path.write_bytes(pm.png(np.zeros((1, 4), np.uint8), body=b"\0" + row, depth=2, ctype=0))
    assert fio.read_png(path).tolist() == [[0, 85, 170, 255]]
    # 8-bit grey with tRNS: the transparent value gets alpha 0
    path.write_bytes(pm.png(np.array([[5, 9]], np.uint8),
                            before=pm.chunk(b"tRNS", struct.pack(">H", 9))))
    assert fio.read_png(path).tolist() == [[[5, 255], [9, 0]]]
    mask = np.zeros((3, 4), bool)
    mask[0, 1:3] = True
    fio.write_png(tmp_path / "m.png", mask)
    np.testing.assert_array_equal(fio.read_mask(tmp_path / "m.png"), mask)


def test_png_without_imagecodecs_names_the_package(tmp_path, monkeypatch):
    (tmp_path / "b.png").write_bytes(pm.png(np.zeros((3, 3), np.uint8)))
    monkeypatch.setitem(sys.modules, "imagecodecs", None)
    with pytest.raises(fio.MissingDependencyError, match=r"imagecodecs.*pip install imagecodecs"):
        fio.write_png(tmp_path / "a.png", np.zeros((3, 3), np.uint8))
    assert not (tmp_path / "a.png").exists()
    with pytest.raises(ImportError, match="imagecodecs"):
        fio.read_png(tmp_path / "b.png")


def _png_bytes(rng):
    return pm.png(rng.integers(0, 65536, (6, 5, 3)).astype(np.uint16))


def test_png_bad_signature(tmp_path, rng):
    path = tmp_path / "sig.png"
    path.write_bytes(b"\x89PNX" + _png_bytes(rng)[4:])
    with _raises_format(path, "not a PNG"):
        fio.read_png(path)


def test_png_bad_crc(tmp_path, rng):
    raw = bytearray(_png_bytes(rng))
    raw[50] ^= 0xFF                          # inside the IDAT payload
    path = tmp_path / "crc.png"
    path.write_bytes(bytes(raw))
    with _raises_format(path, "CRC mismatch", "IDAT"):
        fio.read_png(path)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("where", ["tEXt before IDAT", "tEXt after IDAT", "IHDR", "IEND"])
def test_png_bad_crc_anywhere_is_refused(tmp_path, rng, dtype, where):
    """libpng only warns about an ancillary chunk's bad CRC and imagecodecs
    does not read past the image data: an 8-bit PNG with a damaged tEXt or
    IEND loaded silently through pillow.  Every reader refuses it now."""
    img = rng.integers(0, np.iinfo(dtype).max + 1, (4, 5)).astype(dtype)
    text = pm.chunk(b"tEXt", b"key\0value", bad_crc=True)
    raw = bytearray(pm.png(img, before=text if where == "tEXt before IDAT" else b"",
                           after=text if where == "tEXt after IDAT" else b""))
    if where == "IHDR":
        raw[29] ^= 1
    elif where == "IEND":
        raw[-1] ^= 1
    path = tmp_path / "crc.png"
    path.write_bytes(bytes(raw))
    name = where.split()[0]
    for reader in (fio.read_png, fio.read_image, fio.read_gray, fio.read_mask):
        with _raises_format(path, "CRC mismatch", name):
            reader(path)


def test_png_truncated(tmp_path, rng):
    raw = _png_bytes(rng)
    path = tmp_path / "cut.png"
    path.write_bytes(raw[:-30])
    with _raises_format(path, "truncated"):
        fio.read_png(path)
    path.write_bytes(raw[:20])
    with _raises_format(path, "IHDR"):
        fio.read_png(path)
    path.write_bytes(raw[:-12])              # everything but IEND
    with _raises_format(path, "truncated", "IEND"):
        fio.read_png(path)


def test_png_image_data_wrong_size(tmp_path, rng):
    """The image data must inflate to exactly the header's size: one row
    short, one byte long, or a stream cut before its end are refused (libpng
    would only warn about the extra data)."""
    img = rng.integers(0, 65536, (6, 5, 3)).astype(np.uint16)
    path = tmp_path / "rows.png"
    path.write_bytes(pm.png(img, size=(5, 7)))   # the same rows under a header of 7
    with _raises_format(path, "after decompression", "truncated"):
        fio.read_png(path)
    path.write_bytes(pm.png(img, body=pm.image_data(img) + b"\0"))
    with _raises_format(path, "too long"):
        fio.read_png(path)
    cut = zlib.compressobj()
    stream = cut.compress(pm.image_data(img)) + cut.flush(zlib.Z_SYNC_FLUSH)  # no final block
    path.write_bytes(pm.SIGNATURE + pm.ihdr(5, 6, 16, 2) + pm.chunk(b"IDAT", stream)
                     + pm.chunk(b"IEND", b""))
    with _raises_format(path, "cut short"):
        fio.read_png(path)
    path.write_bytes(pm.SIGNATURE + pm.ihdr(5, 6, 16, 2)
                     + pm.chunk(b"IDAT", zlib.compress(pm.image_data(img)) + b"junk")
                     + pm.chunk(b"IEND", b""))
    with _raises_format(path, "after the end of the compressed"):
        fio.read_png(path)


def test_png_corrupt_zlib_stream_and_filter(tmp_path):
    path = tmp_path / "z.png"
    path.write_bytes(pm.SIGNATURE + pm.ihdr(2, 2, 16, 0) + pm.chunk(b"IDAT", b"not zlib data")
                     + pm.chunk(b"IEND", b""))
    with _raises_format(path, "corrupt PNG image data"):
        fio.read_png(path)
    img = np.zeros((2, 2), np.uint16)
    path.write_bytes(pm.png(img, body=b"\x07" + bytes(4) + b"\0" + bytes(4)))
    with _raises_format(path, "corrupt PNG", "filter"):
        fio.read_png(path)


def test_png_bad_header_fields(tmp_path):
    path = tmp_path / "h.png"
    for depth, ctype in ((16, 3), (4, 2), (8, 5), (3, 0)):
        path.write_bytes(pm.png(np.zeros((2, 2), np.uint8), depth=depth, ctype=ctype))
        with _raises_format(path, "bad PNG header", f"bit depth {depth}"):
            fio.read_png(path)


# ---------------------------------------------------------------- KITTI
def test_kitti_round_trip_and_encoding(tmp_path, rng):
    flow = (np.round(_flow(rng, 8, 9, 50.0) * 64) / 64).astype(np.float32)  # on the 1/64 grid
    flow[1, 2] = np.nan
    flow[3, 4, 0] = 5e9
    path = tmp_path / "k.png"
    fio.write_kitti_flow(path, flow)
    raw = fio.read_png(path)
    assert raw.dtype == np.uint16 and raw.shape == (8, 9, 3)
    # R = u * 64 + 2^15, G = v * 64 + 2^15, B = valid
    assert raw[0, 0, 0] == flow[0, 0, 0] * 64 + 32768
    assert raw[0, 0, 1] == flow[0, 0, 1] * 64 + 32768
    assert raw[0, 0, 2] == 1
    assert raw[1, 2].tolist() == [0, 0, 0] and raw[3, 4].tolist() == [0, 0, 0]
    back = fio.read_kitti_flow(path)
    ok = fio.flow_valid(flow)
    assert np.isnan(back[~ok]).all()
    np.testing.assert_array_equal(back[ok], flow[ok])
    np.testing.assert_array_equal(fio.read_flow(path), back)   # dispatch by content


def test_kitti_quantisation_and_clipping(tmp_path):
    flow = np.array([[[0.01, -0.02], [511.9, -512.0]], [[600.0, 0.0], [1 / 64, 1 / 128]]],
                    np.float32)
    path = tmp_path / "q.png"
    with pytest.warns(RuntimeWarning, match="clipped"):
        fio.write_kitti_flow(path, flow)
    back = fio.read_kitti_flow(path)
    assert np.abs(back[0, 0] - flow[0, 0]).max() <= 1 / 128
    assert back[1, 0, 0] == 65535 / 64 - 512          # clipped to the largest code
    assert back[1, 1, 0] == 1 / 64


def test_kitti_rejects_8bit_png(tmp_path):
    path = tmp_path / "eight.png"
    path.write_bytes(pm.png(np.zeros((3, 3, 3), np.uint8)))
    with _raises_format(path, "KITTI", "16-bit"):
        fio.read_kitti_flow(path)


def test_write_flow_dispatch_by_name(tmp_path, rng):
    flow = (np.round(_flow(rng, 4, 5) * 64) / 64).astype(np.float32)
    fio.write_flow(tmp_path / "a.flo", flow)
    fio.write_flow(tmp_path / "a.png", flow)
    assert (tmp_path / "a.flo").read_bytes()[:4] == b"PIEH"
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"
    np.testing.assert_array_equal(fio.read_flow(tmp_path / "a.flo"),
                                  fio.read_flow(tmp_path / "a.png"))
    (tmp_path / "junk.dat").write_bytes(b"hello world")
    with _raises_format(tmp_path / "junk.dat", "not a flow file"):
        fio.read_flow(tmp_path / "junk.dat")


# ---------------------------------------------------------------- grey / masks
def test_read_gray_colour_and_16bit(tmp_path):
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[0, 0] = (255, 0, 0)
    rgb[0, 1] = (0, 255, 0)
    rgb[1, 0] = (0, 0, 255)
    rgb[1, 1] = (100, 100, 100)
    fio.write_pnm(tmp_path / "c.ppm", rgb)
    g = fio.read_gray(tmp_path / "c.ppm")
    np.testing.assert_allclose(g, [[0.299 * 255, 0.587 * 255], [0.114 * 255, 100]], rtol=1e-6)
    fio.write_pnm(tmp_path / "s.pgm", np.array([[0, 1000]], np.uint16), maxval=1000)
    np.testing.assert_allclose(fio.read_gray(tmp_path / "s.pgm"), [[0, 255]])
    np.testing.assert_allclose(fio.read_gray(tmp_path / "s.pgm", scale=1.0), [[0, 1]])


def test_read_image_unknown_format(tmp_path):
    (tmp_path / "x.jpg").write_bytes(b"\xff\xd8\xff\xe0 jpeg")
    with _raises_format(tmp_path / "x.jpg", "corrupt or unsupported JPEG header"):
        fio.read_image(tmp_path / "x.jpg")
    (tmp_path / "y.png").write_bytes(b"GIF9 not anything")
    with _raises_format(tmp_path / "y.png", "not an image in a supported format", "GIF9"):
        fio.read_image(tmp_path / "y.png")
