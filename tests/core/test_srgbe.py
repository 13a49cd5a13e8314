"""Tests for the signed sRGBE codec (nearfield.srgbe)."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from nearfield import srgbe
from nearfield.srgbe import decode, encode, encode_float, max_abs_error


def _exponent_of(q):
    return q[..., 3].astype(np.int64) - srgbe.ALPHA_BIAS


def _exact_error_ok(x, q):
    """Exact check |(c-128) 2^e / 255 - x| <= 2^e / 510 for every channel, with Fractions."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(q).reshape(-1, 4)
    for xp, qp in zip(x, q):
        e = int(qp[3]) - 126
        scale = Fraction(2) ** e
        for xc, c in zip(xp, qp[:3]):
            dec = (int(c) - 128) * scale / 255
            if abs(dec - Fraction(float(xc))) > scale / 510:
                return False
    return True


def _signed_hdr(rng, n, lo=-30, hi=30):
    mag = 10.0 ** rng.uniform(lo, hi, size=(n, 3))
    sign = rng.choice([-1.0, 1.0], size=(n, 3))
    x = sign * mag
    # Some pixels with channels of very different size, and some exact zeros.
    x[::7, 1] *= 1e-6
    x[::11, 2] = 0.0
    return x


def test_random_hdr_within_bounds_float64():
    rng = np.random.default_rng(12345)
    x = _signed_hdr(rng, 20000)
    q = encode(x)
    d = decode(q, dtype=np.float64)
    err = np.abs(d - x)
    m = np.max(np.abs(x), axis=-1)
    bound = max_abs_error(x)
    # float64 decode is correctly rounded: allow one ulp of the decoded value on top.
    slack = np.spacing(np.abs(d)).max(axis=-1)
    assert np.all(err.max(axis=-1) <= bound + slack)
    # (the float64 bound is rounded up by one ulp; equality holds at m = 2^(e-2))
    assert np.all(bound <= 2.0 / 255.0 * m * (1 + 2.0**-50))
    assert np.all(bound > m / 255.0)
    # Exact rational check on a subsample.
    assert _exact_error_ok(x[:500], q[:500])


def test_random_hdr_exact_float32():
    """For float32 input the check |(c-128) 2^e - 255 x| <= 2^(e-1) is exact in float64."""
    rng = np.random.default_rng(7)
    x = _signed_hdr(rng, 50000, -37, 38).astype(np.float32)
    q = encode(x)
    e = _exponent_of(q)[..., None]
    c = q[..., :3].astype(np.float64) - 128.0
    lhs = np.abs(np.ldexp(c, e) - 255.0 * x.astype(np.float64))
    assert np.all(lhs <= np.ldexp(0.5, e))


def test_float32_decode_bound():
    rng = np.random.default_rng(99)
    x = _signed_hdr(rng, 20000).astype(np.float32)
    d = decode(encode(x))
    assert d.dtype == np.float32 and d.shape == x.shape
    err = np.abs(d.astype(np.float64) - x.astype(np.float64))
    slack = 0.5 * np.spacing(np.abs(d)).astype(np.float64).max(axis=-1)
    assert np.all(err.max(axis=-1) <= max_abs_error(x) + slack)


finite64 = st.floats(
    min_value=-(2.0**128) * (1 - 2.0**-53),
    max_value=(2.0**128) * (1 - 2.0**-53),
    allow_nan=False,
    allow_infinity=False,
)


@settings(max_examples=300, deadline=None)
@given(hnp.arrays(np.float64, (4, 3), elements=finite64))
def test_property_float64_exact_bound(x):
    q = encode(x)
    assert _exact_error_ok(x, q)
    d = decode(q, dtype=np.float64)
    m = np.max(np.abs(x), axis=-1)
    bound = max_abs_error(x)
    assert np.all(np.abs(d - x).max(axis=-1) <= bound + np.spacing(np.abs(d)).max(axis=-1))
    big = m >= 2.0**-128
    assert np.all(bound[big] <= 2.0 / 255.0 * m[big] * (1 + 2.0**-50))
    assert np.all(bound[~big] == max_abs_error(np.zeros(3)))
    # Decoded sign never opposes the input sign; it is kept above the half step.
    half = np.ldexp(1.0 / 510.0, _exponent_of(q))[..., None]
    assert np.all(np.sign(d) * np.sign(x) >= 0)
    keep = np.abs(x) > half
    assert np.all(np.sign(d[keep]) == np.sign(x[keep]))


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from([16, 32]).flatmap(
        lambda w: hnp.arrays(
            np.float16 if w == 16 else np.float32,
            (3, 3),
            elements=st.floats(allow_nan=False, allow_infinity=False, width=w),
        )
    )
)
def test_property_float16_32(x):
    q = encode(x)
    assert _exact_error_ok(x, q)
    # encode_float then 8-bit quantisation equals encode
    f = encode_float(x)
    assert np.array_equal(np.rint(f.astype(np.float64) * 255.0).astype(np.uint8), q)
    np.testing.assert_array_equal(decode(f), decode(q))


def test_zero_and_negative_zero():
    x = np.array([[0.0, 0.0, 0.0], [-0.0, -0.0, -0.0], [0.0, -0.0, 0.0]])
    for dt in (np.float16, np.float32, np.float64):
        q = encode(x.astype(dt))
        assert np.array_equal(q, np.broadcast_to(srgbe.CANONICAL_ZERO, (3, 4)))
        for out in (np.float32, np.float64):
            d = decode(q, dtype=out)
            assert np.all(d == 0.0)
            assert not np.any(np.signbit(d))  # always +0.0
    # A zero channel next to a non-zero one decodes to exactly +0.0 as well.
    d = decode(encode(np.array([-3.7, -0.0, 0.0])), dtype=np.float64)
    assert d[1] == 0.0 and d[2] == 0.0 and not np.signbit(d[1:]).any()
    # float input (what a texel read gives) of the canonical zero
    d = decode(srgbe.CANONICAL_ZERO.astype(np.float32) / np.float32(255))
    assert np.all(d == 0.0)


def test_codes_are_symmetric():
    rng = np.random.default_rng(3)
    x = _signed_hdr(rng, 5000)
    q, qn = encode(x), encode(-x)
    assert np.array_equal(q[..., 3], qn[..., 3])
    assert np.array_equal(256 - q[..., :3].astype(int), qn[..., :3].astype(int))
    assert q[..., :3].min() >= 1


def test_float32_denormals():
    tiny = np.float32(2.0**-149)  # smallest float32 denormal
    x = np.array(
        [[tiny, 0, 0], [-tiny, tiny, 0], [np.float32(1.5 * 2.0**-129), -np.float32(2.0**-130), 0],
         [np.float32(2.0**-128), 0, 0], [np.float32(1e-39), np.float32(-5e-40), 0]],
        dtype=np.float32,
    )
    q = encode(x)
    assert np.all(q[:, 3] == 0)  # clamped to the smallest exponent, not flushed
    assert np.array_equal(q[0], srgbe.CANONICAL_ZERO)  # below 2^-126/510: zero code
    assert _exact_error_ok(x, q)
    d = decode(q, dtype=np.float64)
    assert np.all(np.abs(d - x) <= 2.0**-126 / 510)
    assert d[0, 0] == 0.0
    # Channels above the half step 2^-126/510 keep their sign.
    assert d[2, 0] > 0 and d[4, 0] > 0 and d[4, 1] < 0
    assert np.all(max_abs_error(x) == max_abs_error(np.zeros(3)))


def test_float16_denormals_and_max():
    sub = np.float16(2.0**-24)  # smallest float16 denormal
    x = np.array([[sub, -sub, 0], [np.float16(65504), np.float16(-65504), np.float16(1)],
                  [np.float16(6.1e-5), np.float16(-3e-6), np.float16(2.0**-20)]], dtype=np.float16)
    q = encode(x)
    assert _exponent_of(q)[0] == -22
    assert _exponent_of(q)[1] == 17  # floor(log2 65504) = 15
    assert _exact_error_ok(x, q)
    d = decode(q, dtype=np.float64)
    assert np.all(np.sign(d[0, :2]) == [1, -1])
    assert np.all(np.abs(d - x.astype(np.float64)).max(axis=-1) <= max_abs_error(x))


def test_largest_float32():
    fmax = np.finfo(np.float32).max
    x = np.array([[fmax, -fmax, 0], [fmax, 1.0, -1e30]], dtype=np.float32)
    q = encode(x)  # fits: e = 129, no overflow
    assert np.all(q[:, 3] == 255)
    assert q[0, 0] == 255 and q[0, 1] == 1 and q[0, 2] == 128
    assert _exact_error_ok(x, q)
    d = decode(q)
    assert d.dtype == np.float32 and np.all(np.isfinite(d))
    assert d[0, 0] == np.float32(srgbe.MAX_DECODED) and d[0, 1] == -np.float32(srgbe.MAX_DECODED)
    assert np.isclose(srgbe.MAX_DECODED, 3.3895e38, rtol=1e-4)
    assert abs(float(d[0, 0]) - float(fmax)) <= 2.0**129 / 510


def test_every_byte_pattern_decodes_finite():
    c = np.arange(256, dtype=np.uint8)
    q = np.stack(np.broadcast_arrays(c[:, None], c[:, None], c[:, None], c[None, :]), axis=-1)
    d = decode(q)
    assert np.all(np.isfinite(d))
    assert np.all(np.abs(d.astype(np.float64)) <= srgbe.MAX_DECODED * (1 + 1e-7))
    # byte 0 reads as code 1
    np.testing.assert_array_equal(d[0], d[1])


def test_nonfinite_raises():
    for bad in (np.nan, np.inf, -np.inf):
        x = np.ones((2, 5, 3))
        x[1, 2, 0] = bad
        x[0, 0, 2] = bad
        for f in (encode, encode_float, max_abs_error):
            with pytest.raises(ValueError, match="2 non-finite"):
                f(x)
    with pytest.raises(ValueError, match="non-finite"):
        encode(np.array([np.float16(np.inf), 0, 0], dtype=np.float16))


def test_overflow_raise_and_clip():
    x = np.array([[1e39, -2.0, 0.5], [1.0, 2.0, 3.0], [-(2.0**128), 0, 0]])
    with pytest.raises(ValueError, match=r"2\*\*128.*1e\+39") as info:
        encode(x)
    assert "\n" not in str(info.value)
    assert "2 pixel" in str(info.value)
    with pytest.raises(ValueError):
        encode_float(x)
    with pytest.raises(ValueError):
        max_abs_error(x)
    # Just below the limit is fine.
    ok = np.array([np.nextafter(2.0**128, 0), -1.0, 0])
    q = encode(ok)
    assert q[3] == 255 and _exact_error_ok(ok, q)

    q = encode(x, overflow="clip")
    assert np.all(q[[0, 2], 3] == 255)
    d = decode(q, dtype=np.float64)
    assert d[0, 0] == srgbe.MAX_DECODED and d[2, 0] == -srgbe.MAX_DECODED
    assert np.all(d[[0, 2], 1:] == 0.0)  # -2, 0.5: far below the step at e = 129
    assert np.array_equal(q[1], encode(x[1]))
    b = max_abs_error(x, overflow="clip")
    assert np.all(np.abs(d - x).max(axis=-1) <= b * (1 + 1e-15))
    assert b[0] == pytest.approx(1e39 - srgbe.MAX_DECODED)
    f = encode_float(x, overflow="clip")
    assert np.array_equal(np.rint(f.astype(np.float64) * 255).astype(np.uint8), q)
    with pytest.raises(ValueError, match="overflow must be"):
        encode(x, overflow="wrap")


def test_encode_float_quantises_to_encode():
    rng = np.random.default_rng(2024)
    for dt in (np.float16, np.float32, np.float64):
        x = _signed_hdr(rng, 30000, -7 if dt == np.float16 else -30, 4 if dt == np.float16 else 30)
        x = x.astype(dt)
        f = encode_float(x)
        q = encode(x)
        assert f.dtype == np.float32 and f.shape == x.shape[:-1] + (4,)
        assert f[..., :3].min() >= np.float32(1 / 255) and f.max() <= 1.0
        scaled = f.astype(np.float64) * 255.0
        assert np.array_equal(np.rint(scaled).astype(np.uint8), q)
        # kept well away from the rounding boundaries c +- 1/2
        assert np.all(np.abs(scaled - q) <= 0.5 - 2.0**-14)
        # float32 product also agrees (no ties to break differently)
        assert np.array_equal(np.rint(f * np.float32(255)).astype(np.uint8), q)
        # encode_float is the DESIGN rgb with offset 128/255, to float32 precision
        e = _exponent_of(q)[..., None]
        exact = np.clip(np.ldexp(x.astype(np.float64), -e) + 128.0 / 255.0, 1 / 255, 1.0)
        assert np.all(np.abs(f[..., :3] - exact) <= 6e-7)
        assert np.array_equal(np.rint(f[..., 3].astype(np.float64) * 255), q[..., 3])


def test_output_dtype_and_shape():
    x = np.zeros((2, 3, 5, 3), dtype=np.float32)
    q = encode(x)
    assert q.dtype == np.uint8 and q.shape == (2, 3, 5, 4)
    assert encode([1.0, -2.0, 3.0]).shape == (4,)
    assert encode(np.zeros((0, 3))).shape == (0, 4)
    assert decode(q).shape == (2, 3, 5, 3) and decode(q).dtype == np.float32
    assert decode(q, dtype=np.float64).dtype == np.float64
    assert max_abs_error(x).shape == (2, 3, 5)
    assert encode(np.array([1, -2, 3])).dtype == np.uint8  # integer input accepted
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        encode(np.zeros((4, 4)))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        decode(np.zeros((4, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="dtype"):
        decode(q, dtype=np.float16)
    with pytest.raises(ValueError, match="outside"):
        decode(np.full((1, 4), 1.5))
    with pytest.raises(ValueError, match="0..255"):
        decode(np.full((1, 4), 300))
    with pytest.raises(TypeError):
        encode(np.zeros(3, dtype=complex))


def test_known_codes():
    # 1.0: e = 2, v = 1/4, c = 128 + round(63.75) = 192; alpha = 128
    assert encode([1.0, -1.0, 0.0]).tolist() == [192, 64, 128, 128]
    # 0.75: e = 1, v = 0.375, c = 128 + round(95.625) = 224
    assert encode([0.75, 0.0, 0.0]).tolist() == [224, 128, 128, 127]
    d = decode(np.array([192, 64, 128, 128], dtype=np.uint8), dtype=np.float64)
    assert d.tolist() == [64 * 4 / 255, -64 * 4 / 255, 0.0]


def test_glsl_formula_emulated_in_float32():
    """The GLSL_DECODE formula, evaluated in float32 as a GPU would, matches decode()."""
    c = np.arange(256, dtype=np.uint8)
    q = np.stack(np.broadcast_arrays(c[:, None], c[:, None], c[:, None], c[None, :]), axis=-1)
    t = (q.astype(np.float64) / 255.0).astype(np.float32)  # UNORM texel read
    f255 = np.float32(255.0)
    cc = np.clip(np.floor(t[..., :3] * f255 + np.float32(0.5)), 1, 255).astype(np.float32)
    e = np.floor(t[..., 3] * f255 + np.float32(0.5)) - np.float32(126.0)
    k = np.float32(4.0) / np.float32(255.0)
    ref = decode(q, dtype=np.float64)
    normal = np.abs(ref) >= np.finfo(np.float32).tiny
    p_exact = np.ldexp(np.float32(1.0), (e - 2).astype(np.int32)[..., None])  # ldexp variant
    with np.errstate(under="ignore"):
        p_exp2 = np.exp2(e - np.float32(2.0))[..., None]  # exp2 variant (inexact by ~1 ulp)
        bits = (np.maximum(e.astype(np.int32) + 125, 0) << 23).astype(np.int32)
        p_bits = bits.view(np.float32)[..., None]  # intBitsToFloat variant (GLSL 3.30)
    for p, tol in ((p_exact, 2.0**-23), (p_exp2, 2.0**-21), (p_bits, 2.0**-23)):
        with np.errstate(under="ignore"):
            g = ((cc - np.float32(128.0)) * k) * p
        assert g.dtype == np.float32 and np.all(np.isfinite(g))
        assert np.all(g[128] == 0.0) and np.all(ref[128] == 0)
        rel = np.abs(g.astype(np.float64) - ref)[normal] / np.abs(ref[normal])
        assert rel.max() <= tol
    assert "exp2(e - 2.0)" in srgbe.GLSL_DECODE and "exp2(e - 2.0)" in srgbe.__doc__


def test_near_ties_rounded_exactly():
    """Values with 255 v within float64 rounding of a half-integer still get the nearest code."""
    k = np.arange(-127, 127)
    v = (2 * k + 1) / 510.0  # nearest float64 to a tie, just above or below it
    v = v[np.abs(v) < 0.5]
    vs = np.concatenate([v, np.nextafter(v, 1), np.nextafter(v, -1)])
    x = np.stack([vs, np.zeros_like(vs), np.full_like(vs, 0.49)], axis=-1)  # e = 0
    q = encode(x)
    assert np.all(q[:, 3] == 126)
    assert _exact_error_ok(x, q)
    scaled = x * 2.0**-100  # same mantissas at another exponent
    assert _exact_error_ok(scaled, encode(scaled))
    f = encode_float(x)
    assert np.array_equal(np.rint(f.astype(np.float64) * 255).astype(np.uint8), q)
