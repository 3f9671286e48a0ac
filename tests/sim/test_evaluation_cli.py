from pathlib import Path

import cv2
import numpy as np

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
