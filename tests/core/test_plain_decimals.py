"""Plain decimals parsed through an integer parse (services.surface.formats.text._plain_decimals) give what
numpy's correctly rounded parse gives, bit for bit, or hand the text back to it (None)."""

from __future__ import annotations

import numpy as np
import pytest

from services.surface.formats.text import _parse_numbers, _plain_decimals


def numpy_parse(text: bytes) -> np.ndarray:
    return np.fromstring(text, dtype=np.float64, sep=" ")


def assert_as_numpy(text: bytes) -> np.ndarray:
    got = _plain_decimals(text)
    assert got is not None, text[:80]
    np.testing.assert_array_equal(got.view(np.uint64), numpy_parse(text).view(np.uint64))  # bit for bit
    return got


def test_random_decimals_of_every_length_and_scale():
    rng = np.random.default_rng(0)
    words = []
    for digits in range(1, 16):
        for point in range(0, digits + 1):  # the point anywhere, also first (".5") and last ("5.")
            mantissa = rng.integers(0, 10**digits, size=40)
            for m in mantissa:
                text = str(m).zfill(digits)
                word = text[:digits - point] + "." + text[digits - point:] if point else text
                words.append(("-" if rng.random() < 0.5 else "") + word)
    lines = [" ".join(words[i:i + 3]) for i in range(0, len(words), 3)]
    got = assert_as_numpy(("\n".join(lines) + "\n").encode())
    assert len(got) == len(words)


def test_halfway_and_near_halfway_decimals_round_as_numpy():
    # decimals next to the midpoints between neighbouring doubles, where a parse that rounds twice goes wrong
    rng = np.random.default_rng(1)
    x = rng.random(3000)
    words = [f"{v:.15f}"[:17] for v in x] + [f"{v:.14f}" for v in np.nextafter(x, 2)] + ["0.1", "0.2", "0.3"]
    words += [f"{v:.16f}"[:17] for v in rng.random(3000) * 0.9]  # 16 digits, below 2**53
    assert_as_numpy(" ".join(words).encode())


def test_signs_zeros_and_spacing():
    got = assert_as_numpy(b"-0.0 0 -0 -.0 0. 1.5\t-2.25\n\n  7\n")
    assert np.signbit(got[[0, 2, 3]]).all() and not np.signbit(got[[1, 4]]).any()


@pytest.mark.parametrize("text", [
    b"1e5", b"1.5E-3 2", b"inf", b"nan", b"+1", b"1.2.3", b"1-2", b"--1", b"- 1", b". 1", b"-",
    b"9007199254740993", b"0.9007199254740992", b"1234567890123456789", b"1\x0b2", b"1,5", b"0x10",
])
def test_anything_else_is_handed_back_to_numpy(text):
    assert _plain_decimals(text) is None
    parsed = _parse_numbers(text, np.float64)  # and read exactly as before: numpy's parse, or no number
    try:
        expected = numpy_parse(text)
    except ValueError:
        expected = None
    if parsed is None or expected is None:
        assert parsed is None or len(parsed) != len(text.split())
    else:
        np.testing.assert_array_equal(parsed.view(np.uint64), expected.view(np.uint64))


def test_shared_meshes_text_parses_as_numpy(meshes_dir):
    fast = 0
    for path in sorted(meshes_dir.glob("*.obj")):
        data = path.read_bytes()
        text = b"\n".join(line[2:] for line in data.splitlines() if line.startswith(b"v ")) + b"\n"
        fast += _plain_decimals(text) is not None  # (full precision or exponents: handed to numpy)
        np.testing.assert_array_equal(_parse_numbers(text, np.float64).view(np.uint64), numpy_parse(text).view(np.uint64))
    assert fast >= 1
