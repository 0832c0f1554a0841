"""Synthetic footage for the video tests: a textured plane seen by a camera
translating towards it, rendered exactly (no resampling of an image) and
encoded with PyAV itself.

The plane is Z = Z0 in the world; camera k sits at k * t (no rotation), so
its pixel (x, y) sees the plane point C + s d with d = ((x - cx) / f, (y -
cy) / f, 1), s = Z0 - k t_z (pinhole projection, the library's
convention).  The texture is a sum of sinusoids of the plane coordinates
whose wavelengths on the first frame are 7..30 px, so the frames are
smooth and free of aliasing, with an RMS contrast of 35 grey levels (the
sum of 40 sinusoids of random phase is close to Gaussian: values beyond
128 +- 127, clipped, are 3.6 sigma away).  The flow between frames is that of a pure
translation t in front of a fronto-parallel plane: its focus of expansion
is (cx + f t_x / t_z, cy + f t_y / t_z) ([BH] section 2, the FOE)."""
import numpy as np

W, H = 160, 120
F = 120.0
CX, CY = 0.5 * (W - 1), 0.5 * (H - 1)
Z0 = 10.0
FOE = (CX + 20.0, CY - 10.0)
TZ = 0.1                                   # 1 % of the depth per frame
T_STEP = np.array([(FOE[0] - CX) / F * TZ, (FOE[1] - CY) / F * TZ, TZ])


def _texture(seed=5, n=40):
    rng = np.random.default_rng(seed)
    wavelength_px = rng.uniform(7.0, 30.0, n)
    angle = rng.uniform(0, 2 * np.pi, n)
    k = 2 * np.pi / (wavelength_px * Z0 / F)        # per plane unit
    kx, ky = k * np.cos(angle), k * np.sin(angle)
    phase = rng.uniform(0, 2 * np.pi, n)
    amp = rng.uniform(0.5, 1.0, n)
    amp *= 35.0 / np.sqrt(0.5 * np.sum(amp ** 2))   # RMS contrast 35 grey levels
    return kx, ky, phase, amp


def render(k, texture=None, t=T_STEP, width=W, height=H):
    """Frame k (float64, 0..255) of the camera translating by t per frame."""
    kx, ky, phase, amp = texture or _texture()
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    s = Z0 - k * t[2]
    X = k * t[0] + s * (xx - (width - 1) / 2) / F
    Y = k * t[1] + s * (yy - (height - 1) / 2) / F
    img = np.full((height, width), 128.0)
    for i in range(len(kx)):
        img += amp[i] * np.sin(kx[i] * X + ky[i] * Y + phase[i])
    return img


def frames_u8(n, **kw):
    tex = _texture()
    return [np.clip(np.rint(render(k, tex, **kw)), 0, 255).astype(np.uint8) for k in range(n)]


def encode(path, frames, codec, pix_fmt, rate=25, options=None, container=None, colour=False):
    """Encode grey uint8 frames with PyAV (``colour``: as RGB, with a tint,
    so that the decoder's colour conversion is exercised)."""
    import av

    with av.open(str(path), "w", format=container) as out:
        stream = out.add_stream(codec, rate=rate, options=options or {})
        stream.width, stream.height = frames[0].shape[1], frames[0].shape[0]
        stream.pix_fmt = pix_fmt
        for img in frames:
            if colour:
                rgb = np.stack([img, np.clip(img * 0.9 + 10, 0, 255).astype(np.uint8),
                                (255 - img)], axis=2)
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            else:
                frame = av.VideoFrame.from_ndarray(img, format="gray")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
