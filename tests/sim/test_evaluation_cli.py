"""``represent`` and ``recommend``: the figures of a label image, and each bad image or argument
refused with its reason (exit 2) from the image's header, before it is read, never a traceback."""

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from agent.cli import main


def label_image(path: Path) -> Path:
    """A 20 x 12 m field (0.02 m/px) of crop rows with two weed patches, written as a label PNG."""
    img = np.zeros((600, 1000, 3), dtype=np.uint8)  # BGR
    img[:, ::25] = (0, 255, 0)
    cv2.circle(img, (250, 300), 60, (0, 0, 255), -1)
    cv2.circle(img, (750, 200), 30, (0, 0, 255), -1)
    cv2.imwrite(str(path), img)
    return path


def test_recommend_prints_features_and_a_representation(tmp_path, capsys):
    assert main(["recommend", str(label_image(tmp_path / "f.png")), "--gsd-m", "0.02"]) == 0
    out = capsys.readouterr().out
    assert "weed_coverage_pct" in out and "recommended representation" in out


def test_represent_writes_the_table(tmp_path, capsys):
    out_dir = tmp_path / "out"
    code = main(
        ["represent", str(label_image(tmp_path / "f.png")), "--gsd-m", "0.02", "--trials", "1", "--out", str(out_dir)]
    )
    assert code == 0
    for name in ("fidelity.csv", "fidelity.md", "fidelity.png"):
        assert (out_dir / name).is_file()
    table = capsys.readouterr().out
    for kind in ("quadtree", "voronoi", "wedgelet", "bsp_lse", "bsp_region", "hexagon"):
        assert kind in table


def test_missing_or_bad_images_get_a_message(tmp_path, capsys):
    assert main(["recommend", str(tmp_path / "nope.png")]) == 2
    assert "no such image" in capsys.readouterr().err
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    assert main(["represent", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "Traceback" not in capsys.readouterr().err


def _header_only_png(path: Path, width_px: int, height_px: int) -> Path:
    """A PNG whose header declares ``width_px`` x ``height_px`` RGB pixels, with no pixel data."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width_px, height_px, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))
    return path


@pytest.mark.parametrize("command", ["represent", "recommend"])
@pytest.mark.parametrize(
    ("make", "args", "needle"),
    [
        (lambda p: _header_only_png(p, 100_000, 100_000), [], "pixels allowed"),
        (lambda p: _header_only_png(p, 9_000, 9_000), [], "more than the 64000000 pixels allowed"),
        (lambda p: cv2.imwrite(str(p), np.zeros((1, 1, 3), np.uint8)) and p, [], "smaller than one camera footprint"),
        (lambda p: p.write_bytes(b"not a png") and p, [], "not a readable image"),
        (lambda p: cv2.imwrite(str(p), np.zeros((8, 8, 3), np.uint8)) and p, ["--gsd-m", "nan"], "--gsd-m: expected"),
        (lambda p: cv2.imwrite(str(p), np.zeros((8, 8, 3), np.uint8)) and p, ["--gsd-m", "-1"], "--gsd-m: expected"),
    ],
)
def test_a_bad_label_image_is_refused_before_it_is_read(command, make, args, needle, tmp_path, capsys) -> None:
    image = tmp_path / "field.png"
    make(image)
    with pytest.raises(SystemExit) as exit_:
        raise SystemExit(
            main([command, str(image), *args, *(["--out", str(tmp_path / "out")] if command == "represent" else [])])
        )
    assert exit_.value.code == 2
    err = " ".join(capsys.readouterr().err.split())
    assert needle in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()
