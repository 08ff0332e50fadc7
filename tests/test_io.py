"""Tests of stereo_lightning.io: round trips, byte layouts and malformed files."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from stereo_lightning import io
from stereo_lightning.errors import InputError
from tests.data.fixtures import write_palette_png


def _raw_pfm(path: Path, magic: bytes, w: int, h: int, scale: bytes, body: bytes, sep: bytes = b"\n") -> Path:
    path.write_bytes(magic + sep + f"{w} {h}".encode() + sep + scale + sep + body)
    return path


# ----------------------------------------------------------------------------------------- PFM
@pytest.mark.parametrize("shape", [(5, 7), (5, 7, 3)])
def test_pfm_round_trip(tmp_path: Path, shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=shape).astype(np.float32)
    a.flat[3] = np.inf
    p = io.write_pfm(tmp_path / "x.pfm", a)
    b = io.read_pfm(p)
    assert b.dtype == np.float32 and b.shape == shape
    np.testing.assert_array_equal(a, b)


def test_pfm_on_disk_layout_is_little_endian_bottom_up(tmp_path: Path) -> None:
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    data = io.write_pfm(tmp_path / "x.pfm", a, scale=2.0).read_bytes()
    header, body = data.split(b"\n", 3)[:3], data.split(b"\n", 3)[3]
    assert header[0] == b"Pf" and header[1] == b"4 3" and float(header[2]) == -2.0
    rows = np.frombuffer(body, dtype="<f4").reshape(3, 4)
    np.testing.assert_array_equal(rows, a[::-1])  # first stored row is the bottom one


def test_pfm_reads_big_endian_and_loose_headers(tmp_path: Path) -> None:
    a = np.arange(6, dtype=np.float32).reshape(2, 3)
    big = _raw_pfm(tmp_path / "big.pfm", b"Pf", 3, 2, b"1.0", a[::-1].astype(">f4").tobytes())
    np.testing.assert_array_equal(io.read_pfm(big), a)
    # SceneFlow-style header with trailing spaces, and a colour map
    c = np.arange(18, dtype=np.float32).reshape(2, 3, 3)
    loose = tmp_path / "loose.pfm"
    loose.write_bytes(b"PF \n3 2 \n-1.0\n" + c[::-1].astype("<f4").tobytes())
    np.testing.assert_array_equal(io.read_pfm(loose), c)
    crlf = tmp_path / "crlf.pfm"
    crlf.write_bytes(b"Pf\r\n3 2\r\n-1\r\n" + a[::-1].astype("<f4").tobytes())
    np.testing.assert_array_equal(io.read_pfm(crlf), a)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"P5\n3 2\n-1\n" + bytes(24), "not a PFM"),
        (b"Pf\n3 x\n-1\n" + bytes(24), "dimensions"),
        (b"Pf\n-3 2\n-1\n" + bytes(24), "dimensions"),
        (b"Pf\n0 2\n-1\n", "dimensions"),
        (b"Pf\n3 2\n0\n" + bytes(24), "scale"),
        (b"Pf\n3 2\nabc\n" + bytes(24), "scale"),
        (b"Pf\n3 2\n-1\n" + bytes(23), "truncated"),
        (b"Pf\n3 2\n-1\n" + bytes(28), "size mismatch"),
        (b"Pf\n3", "truncated"),
        (b"", "not a PFM"),
    ],
)
def test_pfm_malformed(tmp_path: Path, content: bytes, message: str) -> None:
    p = tmp_path / "bad.pfm"
    p.write_bytes(content)
    with pytest.raises(ValueError, match=message) as err:
        io.read_pfm(p)
    assert str(p) in str(err.value)


def test_missing_files_name_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "nope.pfm"
    for reader in (io.read_pfm, io.read_image, io.read_kitti_disparity, io.read_middlebury_calib, io.read_gray8):
        with pytest.raises(FileNotFoundError, match=r"nope\.pfm"):
            reader(missing)


def test_write_pfm_rejects_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="shape"):
        io.write_pfm(tmp_path / "x.pfm", np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="scale"):
        io.write_pfm(tmp_path / "x.pfm", np.zeros((2, 3)), scale=-1.0)
    assert not (tmp_path / "x.pfm").exists()


# ---------------------------------------------------------------------------------- KITTI PNG
def test_kitti_round_trip(tmp_path: Path) -> None:
    d = np.array([[0.0, 1.0, 2.5, 100.999], [3.0039, 255.99, 0.001, 7.0]], dtype=np.float32)
    valid = np.array([[True, True, True, True], [True, True, True, False]])
    p = io.write_kitti_disparity(tmp_path / "d.png", d, valid)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    expected_raw = np.where(valid, np.floor(d.astype(np.float64) * 256), 0).astype(np.uint16)
    np.testing.assert_array_equal(raw, expected_raw)
    disp, got_valid = io.read_kitti_disparity(p)
    np.testing.assert_array_equal(got_valid, expected_raw > 0)  # 0 and < 1/256 become "no GT"
    np.testing.assert_allclose(disp, expected_raw / 256.0)
    assert disp.dtype == np.float32 and got_valid.dtype == bool


def test_kitti_rejects_8bit_and_rgb(tmp_path: Path) -> None:
    p8 = tmp_path / "eight.png"
    cv2.imwrite(str(p8), np.full((4, 5), 7, np.uint8))
    with pytest.raises(ValueError, match="16-bit") as err:
        io.read_kitti_disparity(p8)
    assert str(p8) in str(err.value)
    rgb = tmp_path / "rgb16.png"
    cv2.imwrite(str(rgb), np.full((4, 5, 3), 700, np.uint16))
    with pytest.raises(ValueError, match="single-channel") as err:
        io.read_kitti_disparity(rgb)
    assert str(rgb) in str(err.value)


# ------------------------------------------------------------------------------- 8-bit / npz
def test_png8_disparity_gray_pgm_palette_and_repeated_rgb(tmp_path: Path) -> None:
    values = np.array([[0, 8, 16], [24, 255, 1]], dtype=np.uint8)
    expected = values / 8.0
    gray = tmp_path / "g.png"
    cv2.imwrite(str(gray), values)
    pgm = tmp_path / "g.pgm"
    cv2.imwrite(str(pgm), values)
    palette = np.stack([np.arange(256)] * 3, axis=1)[::-1]  # index i shows gray 255 - i
    pal = write_palette_png(tmp_path / "p.png", 255 - values, palette)
    rgb = tmp_path / "rgb.png"
    cv2.imwrite(str(rgb), np.repeat(values[:, :, None], 3, axis=2))
    for p in (gray, pgm, pal, rgb):
        disp, valid = io.read_png8_disparity(p, scale=8.0)
        np.testing.assert_array_equal(valid, values > 0)
        np.testing.assert_allclose(disp, np.where(values > 0, expected, 0.0))


def test_png8_rejects_colour_and_16bit(tmp_path: Path) -> None:
    colour = tmp_path / "c.png"
    img = np.zeros((3, 3, 3), np.uint8)
    img[1, 1] = (10, 20, 30)
    cv2.imwrite(str(colour), img)
    with pytest.raises(InputError, match="channels differ") as err:
        io.read_png8_disparity(colour, scale=1.0)
    assert str(colour) in str(err.value)
    deep = tmp_path / "d.png"
    cv2.imwrite(str(deep), np.ones((3, 3), np.uint16))
    with pytest.raises(ValueError, match="8-bit"):
        io.read_png8_disparity(deep, scale=1.0)


def test_npz_disparity(tmp_path: Path) -> None:
    a = np.array([[1.5, np.inf], [0.0, 3.0]], dtype=np.float32)
    np.savez(tmp_path / "d.npz", a, other=np.zeros(3))
    np.testing.assert_array_equal(io.read_npz_disparity(tmp_path / "d.npz"), a)
    with pytest.raises(ValueError, match="no array 'disp'"):
        io.read_npz_disparity(tmp_path / "d.npz", key="disp")
    with pytest.raises(ValueError, match=r"\(H,W\)"):
        io.read_npz_disparity(tmp_path / "d.npz", key="other")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"junk\.npz"):
        io.read_npz_disparity(tmp_path / "junk.npz")


def test_read_disparity_invalid_rules(tmp_path: Path) -> None:
    a = np.array([[0.0, 2.0], [np.inf, 8.0]], dtype=np.float32)
    p = io.write_pfm(tmp_path / "a.pfm", a)
    disp, valid = io.read_disparity(p, "pfm", scale=2.0, invalid="inf")
    np.testing.assert_array_equal(valid, [[True, True], [False, True]])
    np.testing.assert_array_equal(disp, [[0.0, 1.0], [0.0, 4.0]])
    disp, valid = io.read_disparity(p, "pfm", scale=1.0, invalid="zero")
    np.testing.assert_array_equal(valid, [[False, True], [False, True]])
    disp, valid = io.read_disparity(p, "pfm", invalid="none")
    np.testing.assert_array_equal(valid, [[True, True], [False, True]])  # non-finite never valid
    with pytest.raises(ValueError, match="encoding"):
        io.read_disparity(p, "tiff", scale=1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="scale"):
        io.read_disparity(p, "pfm", scale=0.0)
    colour = io.write_pfm(tmp_path / "c.pfm", np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match="single-channel"):
        io.read_disparity(colour, "pfm")


# ------------------------------------------------------------------------------------ images
def test_read_image_channels_and_ranges(tmp_path: Path) -> None:
    bgr = np.zeros((2, 3, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 10, 20, 255  # stored B, G, R
    cv2.imwrite(str(tmp_path / "c.png"), bgr)
    img = io.read_image(tmp_path / "c.png")
    assert img.dtype == np.float32 and img.shape == (2, 3, 3)
    np.testing.assert_allclose(img[0, 0], np.array([255, 20, 10]) / 255.0)  # RGB order
    bgra = np.concatenate([bgr, np.full((2, 3, 1), 7, np.uint8)], axis=2)
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    np.testing.assert_array_equal(io.read_image(tmp_path / "a.png"), img)  # alpha dropped
    cv2.imwrite(str(tmp_path / "g.pgm"), np.full((2, 3), 51, np.uint8))
    g = io.read_image(tmp_path / "g.pgm")
    assert g.shape == (2, 3, 1) and np.allclose(g, 0.2)
    cv2.imwrite(str(tmp_path / "c.ppm"), bgr)
    np.testing.assert_array_equal(io.read_image(tmp_path / "c.ppm"), img)
    cv2.imwrite(str(tmp_path / "d.png"), np.full((2, 3), 65535, np.uint16))
    assert np.allclose(io.read_image(tmp_path / "d.png"), 1.0)
    (tmp_path / "bad.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(ValueError, match=r"bad\.png"):
        io.read_image(tmp_path / "bad.png")


def test_write_image_round_trip_and_conversions(tmp_path: Path) -> None:
    rgb = np.random.default_rng(1).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    p = io.write_image(tmp_path / "x.png", rgb)
    np.testing.assert_array_equal(np.rint(io.read_image(p) * 255).astype(np.uint8), rgb)
    p = io.write_image(tmp_path / "f.png", np.array([[-1.0, 0.5, 2.0]]))
    np.testing.assert_array_equal(cv2.imread(str(p), cv2.IMREAD_UNCHANGED), [[0, 128, 255]])
    p = io.write_image(tmp_path / "b.png", np.array([[True, False]]))
    np.testing.assert_array_equal(cv2.imread(str(p), cv2.IMREAD_UNCHANGED), [[255, 0]])
    with pytest.raises(ValueError, match="NaN"):
        io.write_image(tmp_path / "n.png", np.array([[np.nan]]))
    with pytest.raises(ValueError, match="dtype"):
        io.write_image(tmp_path / "i.png", np.array([[1]], dtype=np.int64))


def test_writes_are_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = io.write_image(tmp_path / "keep.png", np.full((2, 2), 9, np.uint8))
    before = target.read_bytes()
    with pytest.raises(ValueError):
        io.write_image(target, np.zeros((2, 2, 2)))  # rejected before anything is written
    assert target.read_bytes() == before

    def fail(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    for write in (
        lambda: io.write_image(target, np.zeros((2, 2), np.uint8)),
        lambda: io.write_pfm(target, np.zeros((2, 2))),
        lambda: io.write_kitti_disparity(target, np.zeros((2, 2))),
    ):
        with pytest.raises(OSError, match="disk full"):
            write()
    assert target.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["keep.png"]  # no temporary file left behind


# -------------------------------------------------------------------------------------- calib
CALIB_2014 = """cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]
cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]
doffs=131.111
baseline=193.001
width=2964
height=1988
ndisp=280
isint=0
vmin=31
vmax=257
dyavg=0.918
dymax=1.516
camera=Canon EOS
focus=1.25
"""


def test_read_middlebury_calib(tmp_path: Path) -> None:
    p = tmp_path / "calib.txt"
    p.write_text(CALIB_2014)
    c = io.read_middlebury_calib(p)
    assert c["cam0"].shape == (3, 3) and c["cam1"][0, 2] == pytest.approx(1307.839)
    assert c["ndisp"] == 280 and isinstance(c["ndisp"], int)
    assert (c["width"], c["height"], c["isint"]) == (2964, 1988, 0)
    assert c["doffs"] == pytest.approx(131.111) and c["baseline"] == pytest.approx(193.001)
    assert c["vmin"] == 31 and c["dyavg"] == pytest.approx(0.918) and c["dymax"] == pytest.approx(1.516)
    assert c["camera"] == "Canon EOS" and c["focus"] == pytest.approx(1.25)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (CALIB_2014.replace("ndisp=280\n", ""), "ndisp"),
        (CALIB_2014.replace("ndisp=280", "ndisp=28.5"), "integer"),
        (CALIB_2014.replace("ndisp=280", "ndisp=0"), "positive"),
        (CALIB_2014 + "garbage line\n", "key=value"),
        (CALIB_2014.replace("0 0 1]\ncam1", "0 0]\ncam1"), "rows"),
        (CALIB_2014.replace("cam1=[3997.684 0 1307.839; ", "cam1=["), "3x3"),
        (CALIB_2014.replace("baseline=193.001", "baseline=far"), "number"),
    ],
)
def test_read_middlebury_calib_malformed(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "calib.txt"
    p.write_text(text)
    with pytest.raises(ValueError, match=message) as err:
        io.read_middlebury_calib(p)
    assert str(p) in str(err.value)


def test_read_middlebury_calib_optional_ndisp(tmp_path: Path) -> None:
    p = tmp_path / "calib.txt"
    p.write_text("width=10\nheight=5\n")
    assert io.read_middlebury_calib(p, required=()) == {"width": 10, "height": 5}


# ------------------------------------------------------------------------------------------ header sizes
def test_image_size_reads_the_headers(tmp_path: Path) -> None:
    from stereo_lightning.errors import InputError, MissingFileError
    from stereo_lightning.io import image_size, write_image, write_pfm

    rgb = (np.random.default_rng(0).random((7, 9, 3)) * 255).astype(np.uint8)
    write_image(tmp_path / "a.png", rgb)
    write_pfm(tmp_path / "a.pfm", np.zeros((7, 9), np.float32))
    for suffix, image in ((".ppm", rgb), (".pgm", rgb[:, :, 0]), (".jpg", rgb), (".bmp", rgb)):
        cv2.imwrite(str(tmp_path / f"a{suffix}"), image)
    cv2.imwrite(str(tmp_path / "b.pgm"), (np.arange(63).reshape(7, 9) * 1000).astype(np.uint16))
    np.savez(tmp_path / "a.npz", np.zeros((7, 9), np.float32))
    for name in ("a.png", "a.pfm", "a.ppm", "a.pgm", "b.pgm", "a.jpg", "a.bmp", "a.npz"):
        assert image_size(tmp_path / name) == (7, 9), name
    data = (tmp_path / "a.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    (tmp_path / "cut.pfm").write_bytes((tmp_path / "a.pfm").read_bytes()[:-4])
    (tmp_path / "cut.ppm").write_bytes((tmp_path / "a.ppm").read_bytes()[:-10])
    (tmp_path / "garbage.png").write_bytes(b"garbage")
    (tmp_path / "empty.png").write_bytes(b"")
    for name, message in (("cut.png", "truncated PNG"), ("cut.pfm", "truncated PFM data"), ("cut.ppm", "truncated P6"),
                          ("garbage.png", "not a readable image"), ("empty.png", "empty file")):
        with pytest.raises(InputError, match=message):
            image_size(tmp_path / name)
    with pytest.raises(MissingFileError, match=r"missing\.png: no such file"):
        image_size(tmp_path / "missing.png")
