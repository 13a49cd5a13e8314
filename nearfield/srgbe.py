"""Signed sRGBE: signed HDR RGB stored in 8-bit RGBA textures (DESIGN section 8).

The seed formula (DESIGN section 8) is

    e    = floor(log2(max(|R|, |G|, |B|))) + 2
    rgb  = 2^-e * (R, G, B) + 1/2
    a    = (e + 126) / 255
    decode: (R, G, B) = 2^(255*a - 126) * (rgb - 1/2)

With e chosen this way the mantissa ``v = 2^-e * x`` of the largest channel lies in
[1/4, 1/2) and every channel has |v| < 1/2, so rgb lies strictly inside (0, 1).

Codec convention implemented here (what the bytes mean)
-------------------------------------------------------
A pixel is four bytes ``(c_R, c_G, c_B, a)``:

* ``a = e + 126`` (exactly the DESIGN alpha times 255), so e = a - 126 is in [-126, 129].
* ``c = 128 + round(255 * v)`` with ``v = 2^-e * x`` per channel, round to nearest. Exact
  ties cannot occur: 255 v = k + 1/2 needs v = (2k+1)/510, a binary fraction only if 255
  divides 2k+1, i.e. |v| >= 1/2. Encoders emit c in [1, 255].
* decode:  ``x = (c - 128) * 2^e / 255``.

**Deviation from the literal DESIGN formula (to report to the design owners).** The DESIGN
offset 1/2 is replaced by 128/255 in both directions: ``rgb = 2^-e * x + 128/255`` and
``x = 2^e * (rgb - 128/255)`` (equivalently, in byte terms, the zero point is code 128
instead of the non-integer 127.5). Reason: with 8-bit storage ``rgb = c/255`` and 255 odd,
``c/255 - 1/2`` is never zero (128/255 - 1/2 = 1/510), so the literal formula cannot store
0, and every channel that should be zero would decode to +-2^e/510. With the 128/255 offset
code 128 decodes to exactly 0, the quantisation step is still 2^e/255 (the bound below is
the same as for the literal formula), and the codes are symmetric: c(-x) = 256 - c(x).
The exponent/alpha mapping is unchanged. In float terms rgb = 2^-e * x + 128/255 lies in
(1/510, 1 + 1/510); it is clipped to [1/255, 1] (codes 1..255), i.e. v is clipped to
+-127/255. That changes rgb by less than 1/510 and only for |v| > 127/255, where the code
(1 or 255) is the same either way, so the bound below still holds.

Error bound (exact)
-------------------
For a pixel with exponent e (after clamping to the range, see below), every channel obeys

    |decode(encode(x)) - x| <= 2^e / 510          (half of the step 2^e / 255)

exactly, in real arithmetic: the code is the correctly rounded ``255 * v`` (computed with
an error-free transformation, also for float64 input). Because the largest channel has
m = max|x| >= 2^(e-2) when e is not clamped at the bottom, this gives

    2^e / 510 <= (2/255) * m        and, since m < 2^(e-1),  2^e / 510 > m / 255.

At the bottom of the range (m < 2^-128, e clamped to -126) the bound is the absolute
2^-126 / 510 ~= 2.3e-41. ``max_abs_error`` returns the per-pixel bound. The float32 result
of ``decode`` adds its own rounding (at most half a float32 ulp of the decoded value);
``decode(..., dtype=np.float64)`` is correctly rounded from the exact value.

Sign: a channel with |x_c| > 2^e/510 decodes with its own sign; a smaller channel may
decode to exactly 0. The decoded sign is never the opposite of the input sign.

Zero and the exponent range
---------------------------
* Zero (all channels 0, any mix of +0/-0) encodes to the canonical code
  ``(128, 128, 128, 0)`` (e = -126, the bottom of the range) and decodes to exactly +0.0.
  Any channel whose code is 128 decodes to +0.0 (never -0.0).
* Tiny values (m < 2^-128: float32 denormals below 2^-128, all float64 denormals) are not
  given their own exponent: e is clamped to the smallest exponent -126 (not flushed to
  zero). They are encoded with step 2^-126/255; those below 2^-126/510 ~= 2.3e-41 round to
  code 128 and decode to exactly 0. Float16 denormals (>= 2^-24) are far inside the range.
* Large values: e <= 129 holds iff m < 2^128. Every finite float16 and float32 value fits
  (the largest finite float32, (2 - 2^-23) * 2^127, has e = 129 and decodes to
  127/255 * 2^129 ~= 3.3895e38, within the bound). Only float64 input can overflow.
  ``overflow='raise'`` (default) raises CodecError (a ValueError) naming the limit and the largest
  offending magnitude; ``overflow='clip'`` uses e = 129 and saturates each channel to
  +-127/255 * 2^129 = MAX_DECODED (sign kept; the bound then becomes
  max(2^129/510, m - MAX_DECODED), which ``max_abs_error(..., overflow='clip')`` returns).
* NaN or +-Inf input raises CodecError (a ValueError) giving the number of non-finite values.

Byte 0 of a colour channel is never produced by the encoder; the decoder reads it as code 1
(clamps codes to [1, 255]), so any uint8 quadruple decodes to a finite float32 value.

GLSL decode (texture is RGBA8 UNORM; sample with NEAREST / texelFetch, filter after decoding)
-------------------------------------------------------------------------------------------
::

    vec3 srgbe_decode(vec4 t) {
        vec3  c = clamp(floor(t.rgb * 255.0 + 0.5), 1.0, 255.0); // 8-bit codes, exact
        float e = floor(t.a * 255.0 + 0.5) - 126.0;              // exponent -126..129
        return (c - 128.0) * (4.0 / 255.0) * exp2(e - 2.0);     // = (c-128) * 2^e / 255
    }

``exp2(e - 2.0)`` (not ``exp2(e)``) keeps the intermediate finite in float32 for e = 129.
GLSL does not promise an exactly rounded exp2 (allowed error 3 + 2|x| ulp, <= 3e-5
relative, negligible against the step 2^e/255); a bit-exact power of two is
``ldexp((c - 128.0) * (4.0 / 255.0), int(e) - 2)`` (GLSL >= 4.00) or, in GLSL 3.30,
``(c - 128.0) * (4.0 / 255.0) * intBitsToFloat(max(int(e) + 125, 0) << 23)`` (gives 0 for
e <= -125). Code 128 gives exactly 0.0 with any of them. Results with e <= -125
(|x| < 2^-126) are float32 denormals and may be flushed to 0 by the GPU. The first form is
in ``GLSL_DECODE``.

Quantising ``encode_float``: ``encode(x) == round(255 * encode_float(x))``, whether the
product is evaluated in float32 or float64 and whatever the tie rule: ``encode_float`` keeps
255*rgb at least 2^-13 code units away from the rounding boundaries c +- 1/2 (moving rgb by
< 6e-7 from the exact 2^-e x + 128/255 where needed), so no value is near a tie.
"""
from __future__ import annotations

import numpy as np

from .errors import CodecError

__all__ = [
    "E_MIN",
    "E_MAX",
    "ALPHA_BIAS",
    "ZERO_CODE",
    "CANONICAL_ZERO",
    "OVERFLOW_LIMIT",
    "MAX_DECODED",
    "GLSL_DECODE",
    "encode",
    "encode_float",
    "decode",
    "max_abs_error",
]

#: Smallest and largest exponent e (alpha byte 0 and 255).
E_MIN = -126
E_MAX = 129
#: alpha byte = e + ALPHA_BIAS
ALPHA_BIAS = 126
#: The colour code that decodes to exactly zero.
ZERO_CODE = 128
#: Encoding of a zero pixel.
CANONICAL_ZERO = np.array([ZERO_CODE, ZERO_CODE, ZERO_CODE, 0], dtype=np.uint8)
#: Pixels need max |component| < OVERFLOW_LIMIT (= 2**128), i.e. e <= E_MAX.
OVERFLOW_LIMIT = 2.0**128
#: Largest decoded magnitude, 127/255 * 2**129 ~= 3.3895e38 (representable in float32).
MAX_DECODED = 127.0 / 255.0 * 2.0**129

GLSL_DECODE = """\
// Signed sRGBE decode (nearfield.srgbe). t: texel of an RGBA8 UNORM texture read with
// NEAREST filtering or texelFetch; filter after decoding.
vec3 srgbe_decode(vec4 t) {
    vec3  c = clamp(floor(t.rgb * 255.0 + 0.5), 1.0, 255.0); // 8-bit codes, exact
    float e = floor(t.a * 255.0 + 0.5) - 126.0;              // exponent -126..129
    return (c - 128.0) * (4.0 / 255.0) * exp2(e - 2.0);     // = (c-128) * 2^e / 255
}
"""

_V_SAT = 127.0 / 255.0  # |v| is clipped to this (code 1 / 255); harmless below overflow
# 1/510 rounded up, so that the float64 bound is never below the exact one.
_HALF_STEP = float(np.nextafter(1.0 / 510.0, 1.0))
_OVERFLOW_MODES = ("raise", "clip")
# encode_float keeps 255*rgb this far (in code units) from a rounding boundary c +- 1/2.
_TIE_MARGIN = 2.0**-13


def _as_pixels(x) -> np.ndarray:
    """Validate an (..., 3) real array and return it as float64 (exact for f16/f32/f64)."""
    a = np.asarray(x)
    if a.dtype.kind == "f" and a.dtype.itemsize <= 8:
        pass
    elif a.dtype.kind in "iu":
        pass
    else:
        raise TypeError(
            f"sRGBE encode: expected float16/32/64 or integer input, got dtype {a.dtype}"
        )
    if a.ndim == 0 or a.shape[-1] != 3:
        raise CodecError(f"sRGBE encode: expected shape (..., 3), got {a.shape}")
    a = a.astype(np.float64)
    bad = np.count_nonzero(~np.isfinite(a))
    if bad:
        raise CodecError(
            f"sRGBE encode: input has {bad} non-finite value(s) (NaN or Inf) out of {a.size}; "
            "only finite values can be encoded"
        )
    return a


def _exponents(x64: np.ndarray, overflow: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel (m, e, overflowed) with e clamped to [E_MIN, E_MAX]."""
    if overflow not in _OVERFLOW_MODES:
        raise CodecError(f"sRGBE encode: overflow must be 'raise' or 'clip', got {overflow!r}")
    m = np.max(np.abs(x64), axis=-1)
    _, k = np.frexp(m)  # m = f * 2^k, f in [0.5, 1)  =>  floor(log2 m) = k - 1
    e = np.where(m > 0, k.astype(np.int64) + 1, E_MIN)
    e = np.maximum(e, E_MIN)
    over = e > E_MAX
    if over.any():
        if overflow == "raise":
            raise CodecError(
                f"sRGBE encode: {np.count_nonzero(over)} pixel(s) out of range: max |component| "
                f"must be < 2**128 = {OVERFLOW_LIMIT:.8g}, got {float(m[over].max())!r} "
                "(use overflow='clip' to saturate)"
            )
        e = np.minimum(e, E_MAX)
    return m, e, over


def _quantise(x64: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Codes c = 128 + round(255 v), v = 2^-e x, rounded exactly; also the residual 255v - n."""
    v = np.ldexp(x64, -e[..., None])  # exact: e >= -126 only scales tiny values up
    v = np.clip(v, -_V_SAT, _V_SAT)  # saturation ('clip'); no effect on the code otherwise
    # 255 v = 256 v - v, computed as s + err exactly (Knuth TwoSum; 256 v is exact).
    a = v * 256.0
    b = -v
    s = a + b
    a_ = s - b
    b_ = s - a_
    err = (a - a_) + (b - b_)
    n = np.rint(s)
    r = s - n  # exact (Sterbenz)
    # s can only be on the wrong side of the true value at a half-integer s.
    n = n + ((r == 0.5) & (err > 0)) - ((r == -0.5) & (err < 0))
    resid = (s - n) + err  # 255 v - n, |resid| < 1/2 (up to rounding)
    codes = (n + ZERO_CODE).astype(np.int64)
    return codes, resid


def encode(x, overflow: str = "raise") -> np.ndarray:
    """Encode signed HDR RGB (..., 3) as signed sRGBE bytes (..., 4) uint8.

    Bytes are (c_R, c_G, c_B, e + 126) with c = 128 + round(255 * 2^-e * x); see the module
    docstring for the convention, the exact error bound 2^e/510 per channel and the handling
    of zero, tiny values, overflow (``overflow='raise'`` or ``'clip'``) and NaN/Inf.
    """
    x64 = _as_pixels(x)
    _, e, _ = _exponents(x64, overflow)
    codes, _ = _quantise(x64, e)
    out = np.empty(x64.shape[:-1] + (4,), dtype=np.uint8)
    out[..., :3] = codes
    out[..., 3] = e + ALPHA_BIAS
    return out


def encode_float(x, overflow: str = "raise") -> np.ndarray:
    """Unquantised signed sRGBE, float32 (..., 4) in [0, 1]: what a shader writes before storage.

    rgb = 2^-e * x + 128/255 clipped to [1/255, 1] (a change of < 1/510, only where the
    code is 1 or 255 anyway), alpha = (e + 126)/255.
    Quantising with round(255 * value) gives ``encode(x)``: rgb is kept at least 2^-13 code
    units (minus float32 rounding, < 2^-16) inside the code's rounding interval, so the
    product may be evaluated in float32 or float64 and the tie rule does not matter. This
    moves rgb by at most 2^-13/255 + half a float32 ulp (< 6e-7) from the exact value.
    """
    x64 = _as_pixels(x)
    _, e, _ = _exponents(x64, overflow)
    codes, resid = _quantise(x64, e)
    # Keep rgb at least _TIE_MARGIN code units inside the code's rounding interval, so that
    # round(255 * f) gives the code in float32 or float64 arithmetic with any tie rule.
    cf = codes.astype(np.float64)
    g = np.clip(cf + resid, cf - (0.5 - _TIE_MARGIN), cf + (0.5 - _TIE_MARGIN))
    f = np.clip((g / 255.0).astype(np.float32), np.float32(1 / 255), np.float32(1.0))
    out = np.empty(x64.shape[:-1] + (4,), dtype=np.float32)
    out[..., :3] = f
    out[..., 3] = ((e + ALPHA_BIAS) / 255.0).astype(np.float32)
    return out


def decode(q, dtype=np.float32) -> np.ndarray:
    """Decode signed sRGBE (..., 4) to RGB (..., 3) of ``dtype`` (float32 or float64).

    ``q`` is uint8 (or any integer array with values 0..255), or float in [0, 1] (a texel as
    read from an RGBA8 UNORM texture): then every byte is round(255 * value), rgb included, so
    float input follows 8-bit semantics exactly like the GLSL decoder. Colour codes are
    clamped to [1, 255]; x = (c - 128) * 2^(a - 126) / 255, code 128 gives exactly +0.0.
    """
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise CodecError(f"sRGBE decode: dtype must be float32 or float64, got {dt}")
    a = np.asarray(q)
    if a.ndim == 0 or a.shape[-1] != 4:
        raise CodecError(f"sRGBE decode: expected shape (..., 4), got {a.shape}")
    if a.dtype == np.uint8:
        codes = a.astype(np.int64)
    elif a.dtype.kind in "iu":
        if a.size and (a.min() < 0 or a.max() > 255):
            raise CodecError(
                f"sRGBE decode: integer codes must be in 0..255, got range {a.min()}..{a.max()}"
            )
        codes = a.astype(np.int64)
    elif a.dtype.kind == "f":
        f = a.astype(np.float64)
        finite = np.isfinite(f)
        if not finite.all():
            raise CodecError(
                f"sRGBE decode: input has {np.count_nonzero(~finite)} non-finite value(s)"
            )
        r = np.rint(f * 255.0)
        bad = (r < 0) | (r > 255)
        if bad.any():
            raise CodecError(
                f"sRGBE decode: {np.count_nonzero(bad)} float value(s) outside [0, 1] "
                f"(range {f.min()!r}..{f.max()!r})"
            )
        codes = r.astype(np.int64)
    else:
        raise TypeError(f"sRGBE decode: expected uint8 or float input, got dtype {a.dtype}")
    c = np.clip(codes[..., :3], 1, 255)
    e = codes[..., 3] - ALPHA_BIAS
    out = np.ldexp((c - ZERO_CODE) / 255.0, e[..., None])  # correctly rounded float64
    return out.astype(dt)


def max_abs_error(x, overflow: str = "raise") -> np.ndarray:
    """Per-pixel bound (float64, shape ``x.shape[:-1]``) on |decode(encode(x)) - x| per channel.

    Equals 2^e/510 (rounded up to float64) with e the pixel's clamped exponent, so it is
    <= (2/255) * max|x| whenever max|x| >= 2^-128, and 2^-126/510 below that. With
    ``overflow='clip'`` saturated pixels get max(2^129/510, max|x| - MAX_DECODED).
    The bound is exact in real arithmetic; float32 decoding adds up to half a float32 ulp.
    """
    x64 = _as_pixels(x)
    m, e, over = _exponents(x64, overflow)
    bound = np.ldexp(np.full(e.shape, _HALF_STEP), e)
    if over.any():
        bound = np.where(over, np.maximum(bound, m - MAX_DECODED), bound)
    return bound
