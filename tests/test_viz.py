"""Pictures: the PNG writer (decoded here independently), the Middlebury wheel, event images."""

import struct
import zlib

import numpy as np
import pytest

from evaedge.io.viz import (color_wheel, events_image, faded, flow_to_color, near_events, png_bytes,
                            side_by_side, wheel_image, write_png)


def decode_png(data: bytes) -> np.ndarray:
    """Minimal decoder for 8-bit grey/RGB, filter-0 PNGs; checks signature and every CRC."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        assert crc == zlib.crc32(kind + body), kind
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    assert kind == b"IEND"
    w, h, depth, color, *_ = header
    channels = {0: 1, 2: 3}[color]
    assert depth == 8
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + w * channels)
    assert not raw[:, 0].any()  # filter type 0 on every row
    return raw[:, 1:].reshape(h, w, channels).squeeze(-1) if channels == 1 else \
        raw[:, 1:].reshape(h, w, 3)


@pytest.mark.parametrize("shape", [(7, 5, 3), (4, 9)])
def test_png_round_trip(tmp_path, shape):
    img = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    write_png(tmp_path / "a.png", img)
    np.testing.assert_array_equal(decode_png((tmp_path / "a.png").read_bytes()), img)
    with pytest.raises(ValueError, match="PNG needs"):
        png_bytes(np.zeros((4, 4, 4), np.uint8))


def test_wheel_segments_start_at_the_primary_colours():
    wheel = color_wheel()
    assert wheel.shape == (55, 3)
    starts = {0: (255, 0, 0), 15: (255, 255, 0), 21: (0, 255, 0), 25: (0, 255, 255),
              36: (0, 0, 255), 49: (255, 0, 255)}
    for index, rgb in starts.items():
        assert tuple(wheel[index]) == rgb, index


def test_flow_colours_follow_direction_and_magnitude():
    h = w = 4
    def uniform(u, v):
        return np.stack([np.full((h, w), u, np.float32), np.full((h, w), v, np.float32)])
    assert (flow_to_color(uniform(0, 0)) == 255).all()  # no motion: white
    right = flow_to_color(uniform(3, 0))[0, 0].astype(int)
    left = flow_to_color(uniform(-3, 0))[0, 0].astype(int)
    assert right[0] == 255 and right[1] == 0  # +x is red
    assert left[0] == 0 and left[2] == 255  # −x is cyan-blue
    # half the largest magnitude in the image: the same hue, paler (mixed with white)
    mixed = np.concatenate([uniform(2, 0), uniform(1, 0)], axis=2)
    full, half = flow_to_color(mixed)[0, 0].astype(int), flow_to_color(mixed)[0, -1].astype(int)
    assert (half >= full).all() and half[1] > 100
    # colours only depend on flow relative to the scale
    np.testing.assert_array_equal(flow_to_color(uniform(1, 2)), flow_to_color(uniform(10, 20)))
    beyond = flow_to_color(uniform(2, 0), max_flow=1.0)[0, 0]
    assert tuple(beyond) == tuple(np.floor(0.75 * right).astype(np.uint8))
    assert flow_to_color(np.full((2, 3, 3), np.nan, np.float32)).shape == (3, 3, 3)


def test_flow_under_the_still_threshold_is_white_whatever_the_scale():
    flow = np.zeros((2, 2, 3), np.float32)
    flow[0] = [[0.05, 0.09, 0.11], [0.5, -0.099, 0.0]]
    rgb = flow_to_color(flow, max_flow=0.2, still_px=0.1)
    still = np.hypot(flow[0], flow[1]) < 0.1
    assert (rgb[still] == 255).all() and (rgb[~still] < 255).any(axis=-1).all()
    np.testing.assert_array_equal(flow_to_color(flow, max_flow=0.2)[~still], rgb[~still])
    wheel = wheel_image(21, still=0.3)
    assert (wheel[10, 8:13] == 255).all() and (wheel[10, 3] < 255).any()  # white within 0.3 r


def test_pixels_near_events_and_fading_the_rest():
    near = near_events(np.array([0, 9]), np.array([0, 5]), 6, 10, radius=1)
    expected = np.zeros((6, 10), bool)
    expected[:2, :2] = True
    expected[4:, 8:] = True
    np.testing.assert_array_equal(near, expected)
    rgb = np.zeros((6, 10, 3), np.uint8)
    out = faded(rgb, near, strength=0.3)
    assert (out[near] == 0).all() and (out[~near] == 179).all()  # 255 − round(0.3·255)


def test_events_image_and_composite():
    x = np.array([1, 2, 2]); y = np.array([0, 3, 3]); p = np.array([1, 0, 0])
    img = events_image(x, y, p, 4, 5)
    assert img.shape == (4, 5, 3)
    assert (img[1, 1] == 255).all()  # no events: white
    on, off = img[0, 1].astype(int), img[3, 2].astype(int)
    assert on[2] > on[0] and off[0] > off[2]  # ON blue, OFF red
    out = side_by_side([img, wheel_image(6), np.zeros((2, 3), np.uint8)], gap=2)
    assert out.shape == (6, 5 + 6 + 3 + 4, 3)
    assert (out[:, 5:7] == 255).all() and (out[:2, -3:] == 0).all() and (out[2:, -3:] == 255).all()
