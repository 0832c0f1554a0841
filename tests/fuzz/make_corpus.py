#!/usr/bin/env python3
"""Write the seed corpora of the fuzzers into tests/fuzz/corpus/ (issue 7).

    python3 tests/fuzz/make_corpus.py [OUTDIR]

Deterministic: running it again gives the same files. Needs only the
standard library (the PNG and .flo seeds are encoded here, independently of
python/flowmotion/io.py, so that the readers are fuzzed from files they did
not write).

corpus/api/  inputs of fuzz_api.c: one per method for the flow generators
             (rigid motion, specials, pure rotation, plane, noise, a bad
             row), and for each call (batch, robust, depth, rotation given
             T, moments, Horn-Schunck, names), in the byte layout that
             LLVMFuzzerTestOneInput reads.
corpus/io/   inputs of fuzz_io.py: first byte = reader, then a file: small
             valid .flo (both byte orders, with unknown markers), PGM / PPM
             (8 and 16 bit, comments), 16-bit PNG (grey, RGB, RGBA, each
             filter type), 8-bit and 1-bit PNG, palette and tRNS, an
             ancillary chunk with a bad CRC, KITTI flow PNGs, plus truncated
             variants; BMP and TIFF (8-bit grey, 16-bit RGB: pillow and
             libtiff), .npy and .npz flow (issue 13); some with the lowered
             pixel limit (mode 3) or read through a symbolic link (bit 5).
"""
import os
import pathlib
import struct
import sys
import zlib

HERE = pathlib.Path(__file__).resolve().parent

# fuzz_api.c: methods[] order, then its invalid ids
METHODS = ["bh-translation", "bh-rotation", "bh-lagrange", "bh-general", "bh-ml2",
           "bh-translation-wz", "bh-translation-uv", "subspace-biased", "subspace-dithered",
           "subspace-unbiased", "subspace-whitened", "subspace-optimized"]
OPS = {"estimate": 0, "batch": 3, "robust": 5, "depth": 6, "given": 7, "moments": 8,
       "names": 9, "hs": 10, "all": 11, "sizes": 12}


def u16(v):
    return struct.pack("<H", v & 0xFFFF)


def u32(v):
    return struct.pack("<I", v & 0xFFFFFFFF)


def u64(v):
    return struct.pack("<Q", v & 0xFFFFFFFFFFFFFFFF)


def api_input(w, h, op, method, flow, mask=(0,) * 9, cam_mode=0, opt=None, tail=b"", repeat=1):
    """Bytes in the order fuzz_api.c reads them."""
    out = bytes([(w - 3) % 46, (h - 3) % 46, op, method])
    # camera: mode < 160 ordinary: fx, [fy if mode even], cx, cy as u16 fractions
    out += bytes([cam_mode]) + u16(30000) + u16(32000) + u16(21845) + u16(21845)
    opt = opt or {}
    out += bytes([opt.get("mode", 0), opt.get("spacing", 3) - 1, (opt.get("mask", 7) - 3) // 2,
                  opt.get("separable", 0), opt.get("sigma", 0)])
    out += u64(opt.get("seed", 1)) + bytes([opt.get("iters", 10) - 1])
    out += bytes([1])  # options given (not NULL)
    out += bytes(mask)  # mask mode [+ seed bytes]
    out += bytes([0 if repeat else 1])
    out += bytes(flow)
    return out + tail


def flow_rigid(T=(10, -5, 60), om=(3, -2, 4), zmin=1, zmax=10, specials=0, mode=3):
    b = bytes([mode]) + u64(0x1234567 + sum(T))
    for t, o in zip(T, om):  # fuzz_api.c reads no T for mode 4, no Omega for mode 5
        b += (b"" if mode == 4 else struct.pack("<b", t)) + \
            (b"" if mode == 5 else struct.pack("<b", o))
    if mode != 5:
        b += bytes([zmin - 1, zmax - 5])
    if mode == 3:
        b += bytes([specials]) + bytes(range(5, 5 + specials))
    return b


def api_corpus():
    seeds = {}
    for i, name in enumerate(METHODS):
        seeds[f"{name}-rigid"] = api_input(32, 24, OPS["estimate"], i, flow_rigid())
        seeds[f"{name}-specials"] = api_input(24, 20, OPS["estimate"], i,
                                              flow_rigid(specials=6), mask=(4,) + (7,) * 8)
        seeds[f"{name}-rotation"] = api_input(20, 16, OPS["estimate"], i,
                                              flow_rigid(mode=4))
        seeds[f"{name}-plane"] = api_input(20, 16, OPS["estimate"], i, flow_rigid(mode=5))
    nan_all = bytes([2]) + u64(3) + bytes([5, 5])        # all-equal NaN
    seeds["all-nan"] = api_input(16, 16, OPS["all"], 0, nan_all)
    seeds["all-zero"] = api_input(16, 16, OPS["all"], 0, bytes([1]) + u64(0))
    seeds["all-1e30"] = api_input(16, 16, OPS["all"], 0, bytes([2]) + u64(0) + bytes([8, 9]))
    seeds["all-denormal"] = api_input(16, 16, OPS["all"], 0,
                                      bytes([2]) + u64(0) + bytes([17, 18]))
    seeds["noise-huge"] = api_input(16, 16, OPS["all"], 0, bytes([7]) + u64(9) + bytes([6]))
    seeds["noise-tiny"] = api_input(16, 16, OPS["all"], 0, bytes([7]) + u64(9) + bytes([0]))
    seeds["scaled-1e30"] = api_input(16, 16, OPS["all"], 0,
                                     flow_rigid(mode=6) + bytes([5]))
    seeds["bad-row"] = api_input(24, 16, OPS["all"], 0,
                                 bytes([8]) + u64(4) + struct.pack("<bbb", 10, 0, 60)
                                 + bytes([5, 7]) + bytes(30))
    raw = bytes([0]) + u64(0) + struct.pack("<16f", *([0.5, -0.25, 1e30, float("nan")] * 4))
    seeds["raw-floats"] = api_input(8, 8, OPS["all"], 0, raw)
    for i in (0, 3, 4, 7, 11):
        seeds[f"batch-{METHODS[i]}"] = api_input(
            20, 16, OPS["batch"], i, flow_rigid(),
            tail=bytes([3, 0, 0, 0]) + flow_rigid(T=(5, 5, 40)) + flow_rigid(mode=4) + bytes([1]))
        seeds[f"batch-stride-{METHODS[i]}"] = api_input(
            20, 16, OPS["batch"], i, flow_rigid(), mask=(3,) + (0,) * 8,
            tail=bytes([2, 2, 1]) + bytes([2]) + u64(1) + bytes([5, 5]) + bytes([1]))
    seeds.update(huge_batch_seeds())
    for w, h in ((65536, 32768), (0x7FFFFFFF, 3), (3, 0x7FFFFFFF), (46341, 46341), (-5, 7),
                 (100, 100), (8, 8)):
        seeds[f"sizes-{w}x{h}"] = bytes([0, 0, OPS["sizes"], 0]) + u32(w) + u32(h)
    for i in (3, 4, 7, 10, 11):
        for loss in (1, 2, 3):
            seeds[f"robust-{METHODS[i]}-{loss}"] = api_input(
                40, 32, OPS["robust"], i, flow_rigid(specials=12), tail=bytes([loss, 1]))
    for i in (0, 3, 11):
        seeds[f"depth-{METHODS[i]}"] = api_input(24, 20, OPS["depth"], i, flow_rigid(),
                                                 tail=bytes([1]))
    seeds["depth-any-motion"] = api_input(24, 20, OPS["depth"], 0, flow_rigid(),
                                          tail=bytes([0, 0, 10, 1, 5, 0, 0, 0, 60, 0]))
    seeds["given"] = api_input(24, 20, OPS["given"], 0, flow_rigid(),
                               tail=bytes([0, 10, 0, 246, 0, 60]))
    seeds["moments-mask"] = api_input(24, 20, OPS["moments"], 0, flow_rigid(specials=4),
                                      mask=(6,) + (3,) * 8 + (10,))
    seeds["names"] = bytes([0, 0, OPS["names"], 0, 14]) + b"bh-translation" + bytes([3, 40])
    seeds["hs"] = bytes([20, 12, OPS["hs"], 0, 0, 3, 9, 1, 1, 0]) + u16(60000) + u64(5) + \
        bytes([0, 3, 1])
    seeds["hs-nan"] = bytes([20, 12, OPS["hs"], 0, 0, 2, 5, 1, 1, 0]) + u16(60000) + u64(5) + \
        bytes([2, 3, 1, 5])
    return seeds


def huge_batch_seeds():
    """Batches whose blocks cannot exist in memory (issue 10): the mode byte
    after *done's selects stride 2^62 + k (0xF0), SIZE_MAX - k (0xF1), mask
    stride 2^63 + k (0xF2, with a mask) and a wrapping count (0xF3)."""
    seeds = {}
    for i in (0, 3):
        for mode, name in ((0xF0, "stride-2p62"), (0xF1, "stride-max"), (0xF2, "mask-stride"),
                           (0xF3, "count")):
            for k in (0, 1, 7):
                mask = (3,) + (0,) * 8 if mode == 0xF2 else (0,) * 9
                seeds[f"batch-huge-{name}-k{k}-{METHODS[i]}"] = api_input(
                    20, 16, OPS["batch"], i, flow_rigid(), mask=mask,
                    tail=bytes([2, 0, 0, 0]) + flow_rigid(T=(5, 5, 40)) + bytes([1, mode, k]))
    return seeds


# ---- files for the readers --------------------------------------------------
def flo(w, h, values, big=False):
    e = ">" if big else "<"
    return struct.pack(e + "fii", 202021.25, w, h) + struct.pack(e + f"{2 * w * h}f", *values)


def chunk(kind, payload, bad_crc=False):
    crc = (zlib.crc32(kind + payload) ^ (1 if bad_crc else 0)) & 0xFFFFFFFF
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", crc)


def png(width, height, depth, ctype, rows, filt=0, extra=b""):
    """rows: list of bytes objects (raw scanlines without the filter byte);
    extra: chunks between IHDR and IDAT."""
    body = b"".join(bytes([filt]) + r for r in rows)
    return (b"\x89PNG\r\n\x1a\n"
            + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, depth, ctype, 0, 0, 0))
            + extra + chunk(b"IDAT", zlib.compress(body)) + chunk(b"IEND", b""))


# fuzz_io.py: first byte selects the reader
READERS = ["read_flo", "read_pnm", "read_png", "read_kitti_flow", "read_flow", "read_image",
           "read_gray", "read_mask"]


def bmp24(w, h, rgb_rows):
    """An uncompressed 24-bit BMP (BITMAPINFOHEADER), bottom-up rows."""
    stride = (3 * w + 3) // 4 * 4
    pixels = b"".join(row.ljust(stride, b"\0") for row in reversed(rgb_rows))
    info = struct.pack("<IiiHHIIiiII", 40, w, h, 1, 24, 0, len(pixels), 2835, 2835, 0, 0)
    return b"BM" + struct.pack("<IHHI", 14 + 40 + len(pixels), 0, 0, 54) + info + pixels


def tiff(w, h, bits, samples, data):
    """A little-endian baseline TIFF, one uncompressed strip."""
    n_tags = 9
    ifd_at = 8
    data_at = ifd_at + 2 + 12 * n_tags + 4
    bits_at = data_at + len(data)
    tags = [(256, 3, 1, w), (257, 3, 1, h),
            (258, 3, samples, bits if samples == 1 else bits_at),
            (259, 3, 1, 1), (262, 3, 1, 1 if samples == 1 else 2), (273, 4, 1, data_at),
            (277, 3, 1, samples), (278, 3, 1, h), (279, 4, 1, len(data))]
    ifd = struct.pack("<H", n_tags)
    for tag, kind, count, value in tags:
        ifd += struct.pack("<HHI", tag, kind, count) + (struct.pack("<HH", value, 0) if kind == 3
                                                        else struct.pack("<I", value))
    extra = struct.pack(f"<{samples}H", *([bits] * samples)) if samples > 1 else b""
    return b"II*\0" + struct.pack("<I", ifd_at) + ifd + b"\0\0\0\0" + data + extra


def npy(shape, descr, payload, fortran=False):
    """A version 1.0 .npy file (the NumPy format's header, encoded here)."""
    header = (f"{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': "
              f"{tuple(shape)!r}, }}").encode()
    pad = 64 - (10 + len(header) + 1) % 64
    header += b" " * pad + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + payload


def npz(members, compressed):
    import io
    import zipfile

    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", method) as z:
        for name, data in members.items():
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = method
            z.writestr(info, data)
    return buf.getvalue()


def io_corpus():
    seeds = {}
    vals = [0.5, -1.25, 1e10, 3.0, float("nan"), 2.0, -0.0, 7.5] * 3
    f = flo(4, 3, vals)
    seeds["flo"] = f
    seeds["flo-big-endian"] = flo(3, 2, vals[:12], big=True)
    seeds["flo-truncated"] = f[:-5]
    seeds["flo-bad-size"] = struct.pack("<fii", 202021.25, -1, 7)
    pgm = b"P5\n# a comment\n4 3\n255\n" + bytes(range(12))
    seeds["pgm"] = pgm
    seeds["pgm16"] = b"P5 2 2 65535\n" + struct.pack(">4H", 0, 1000, 40000, 65535)
    seeds["pgm-maxval"] = b"P5 3 1 9 " + bytes([0, 9, 5])
    seeds["ppm"] = b"P6\n2 2\n255\n" + bytes(range(12))
    seeds["pnm-ascii"] = b"P2 2 2 255\n1 2 3 4\n"
    seeds["pgm-truncated"] = pgm[:-4]
    grey16 = [struct.pack(">3H", 0, 30000, 65535), struct.pack(">3H", 1, 2, 3)]
    for filt in range(5):
        seeds[f"png16-grey-f{filt}"] = png(3, 2, 16, 0, grey16, filt)
    rgb16 = [struct.pack(">6H", 32768, 32768, 1, 32832, 32704, 1),
             struct.pack(">6H", 0, 0, 0, 40000, 20000, 1)]
    seeds["kitti"] = png(2, 2, 16, 2, rgb16)
    seeds["kitti-rgba"] = png(1, 2, 16, 6, [struct.pack(">4H", 32768, 32768, 1, 65535)] * 2, 4)
    seeds["png16-ga"] = png(2, 1, 16, 4, [struct.pack(">4H", 1, 2, 3, 4)], 3)
    seeds["png8-grey"] = png(3, 2, 8, 0, [bytes([1, 2, 3]), bytes([4, 5, 6])], 1)
    seeds["png-truncated"] = png(2, 2, 16, 2, rgb16)[:-20]
    seeds["png8-rgb"] = png(2, 2, 8, 2, [bytes(range(6)), bytes(range(6, 12))], 2)
    seeds["png1-grey"] = png(9, 2, 1, 0, [b"\xa5\x80", b"\x0f\x00"])
    seeds["png8-grey-trns"] = png(3, 1, 8, 0, [bytes([0, 7, 9])],
                                  extra=chunk(b"tRNS", struct.pack(">H", 7)))
    seeds["png-palette-trns"] = png(3, 1, 8, 3, [bytes([0, 1, 2])],
                                    extra=chunk(b"PLTE", bytes(range(9)))
                                    + chunk(b"tRNS", b"\x00\x80"))
    seeds["png8-text-bad-crc"] = png(2, 1, 8, 0, [b"\x01\x02"],
                                     extra=chunk(b"tEXt", b"key\0value", bad_crc=True))
    # issue 13: the formats read through pillow / libtiff, and NumPy flow
    seeds["bmp24"] = bmp24(3, 2, [bytes(range(9)), bytes(range(9, 18))])
    seeds["tiff8-grey"] = tiff(3, 2, 8, 1, bytes([0, 50, 100, 150, 200, 250]))
    seeds["tiff16-rgb"] = tiff(2, 1, 16, 3, struct.pack("<6H", 0, 1, 2, 65535, 40000, 3))
    f32 = struct.pack("<12f", 0.5, -1.0, float("nan"), 2.0, 1e10, 3.0, 1.5, -2.5, 0.0, 0.0,
                      4.0, 8.0)
    seeds["npy-f4"] = npy((2, 3, 2), "<f4", f32)
    seeds["npy-f8-fortran"] = npy((1, 2, 2), "<f8", struct.pack("<4d", 1, 2, 3, 4), True)
    seeds["npy-bad-shape"] = npy((2, 3, 3), "<f4", bytes(72))
    seeds["npz-one"] = npz({"flow.npy": npy((2, 3, 2), "<f4", f32)}, False)
    seeds["npz-two-deflated"] = npz({"flow.npy": npy((2, 3, 2), "<f4", f32),
                                     "x.npy": npy((1, 1, 2), "<i2", bytes(4))}, True)
    out = {}
    for name, data in seeds.items():
        # each file once for the reader it is for, and once for the dispatchers
        if name.startswith("flo"):
            targets = [0, 4]
        elif name.startswith("np"):
            targets = [4]
        elif name.startswith(("bmp", "tiff")):
            targets = [5, 6, 7]
        elif name.startswith(("pgm", "ppm", "pnm")):
            targets = [1, 5, 6, 7]
        elif name.startswith("kitti"):
            targets = [3, 4, 2]
        else:
            targets = [2, 5, 6, 7]
        for t in targets:
            out[f"{READERS[t]}-{name}"] = bytes([t]) + data
            if data.startswith(b"\x89PNG"):  # mode 1: the harness repairs the CRCs
                out[f"{READERS[t]}-{name}-crc"] = bytes([t | 8]) + data
        # mode 3: pixel limit 64; bit 5: through a symbolic link
        out[f"{READERS[targets[0]]}-{name}-limit"] = bytes([targets[0] | 24]) + data
        out[f"{READERS[targets[0]]}-{name}-link"] = bytes([targets[0] | 32]) + data
    # mode 2: IHDR fields + raw scanlines, deflated by the harness
    raw = {"grey16": (3, 2, 16, 0, b"\0" + bytes(6) + b"\2" + bytes(range(6))),
           "rgb16": (2, 2, 16, 2, b"\1" + bytes(range(12)) + b"\4" + bytes(range(12))),
           "rgba16": (1, 1, 16, 6, b"\3" + bytes(8)),
           "grey8": (4, 1, 8, 0, b"\0" + bytes([1, 2, 3, 4])),
           "palette": (2, 1, 8, 3, b"\0" + bytes([0, 1])),
           "interlaced": (2, 2, 16, 2, b"\0" * 30)}
    for name, (w, h, depth, ctype, body) in raw.items():
        ihdr = struct.pack(">IIBBBBB", w, h, depth, ctype, 0, 0, 1 if name == "interlaced" else 0)
        for t in (2, 3, 5, 6):
            out[f"{READERS[t]}-assembled-{name}"] = bytes([t | 16]) + ihdr + body
    return out


def main():
    outdir = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "corpus"
    for sub, seeds in (("api", api_corpus()), ("io", io_corpus())):
        d = outdir / sub
        d.mkdir(parents=True, exist_ok=True)
        for name, data in sorted(seeds.items()):
            (d / name).write_bytes(data)
        print(f"{d}: {len(seeds)} seeds")


if __name__ == "__main__":
    main()
