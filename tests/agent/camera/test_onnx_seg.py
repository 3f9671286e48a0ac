"""ONNX segmentation with tiny models the tests build, and a mission flown with one."""

import numpy as np
import pytest
import yaml
from tiny_onnx import red_over_green, red_probability

from agent.camera.onnx_seg import OnnxSegmenter, SegmentationModelError
from agent.cli import main


def _squares(side_px: int, boxes: list[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Green ground with red squares (row, col, side); returns the image and the true mask."""
    image = np.zeros((side_px, side_px, 3), dtype=np.uint8)
    image[...] = (40, 150, 50)
    truth = np.zeros((side_px, side_px), dtype=bool)
    for r, c, s in boxes:
        truth[r : r + s, c : c + s] = True
    image[truth] = (200, 30, 40)
    return image, truth


def test_class_scores_give_the_weed_pixels_exactly(tmp_path):
    seg = OnnxSegmenter(red_over_green(tmp_path / "m.onnx"))
    image, truth = _squares(90, [(5, 5, 20), (50, 40, 30)])
    mask = seg.weed_mask(image, 0.01)
    assert mask.shape == truth.shape and (mask == truth).all()
    assert mask.mean() == pytest.approx((400 + 900) / 8100)
    # weed class 0 is the other class
    other = OnnxSegmenter(tmp_path / "m.onnx", weed_class=0, input_name="image", output_name="scores")
    assert (other.weed_mask(image, 0.01) == ~truth).all()


def test_a_fixed_size_model_gets_the_frame_resized_and_the_mask_back(tmp_path):
    seg = OnnxSegmenter(red_probability(tmp_path / "p.onnx", side_px=64))
    image, truth = _squares(128, [(0, 0, 32), (64, 64, 48)])
    mask = seg.weed_mask(image, 0.01)
    assert mask.shape == (128, 128)
    assert abs(mask.mean() - truth.mean()) < 0.01
    assert (mask == truth).mean() > 0.98


def test_normalisation_is_applied(tmp_path):
    # mean_rgb lifts G above R everywhere: nothing is weed
    seg = OnnxSegmenter(red_over_green(tmp_path / "m.onnx"), mean_rgb=(0.0, -1.0, 0.0))
    image, _ = _squares(40, [(0, 0, 20)])
    assert not seg.weed_mask(image, 0.01).any()


def test_bad_models_and_names_are_named(tmp_path):
    with pytest.raises(SegmentationModelError, match="no ONNX model file"):
        OnnxSegmenter(tmp_path / "missing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(SegmentationModelError, match="not an ONNX model"):
        OnnxSegmenter(junk)
    path = red_over_green(tmp_path / "m.onnx")
    with pytest.raises(SegmentationModelError, match="no input 'rgb'; its inputs: image"):
        OnnxSegmenter(path, input_name="rgb")
    with pytest.raises(SegmentationModelError, match="no output 'logits'; its outputs: scores"):
        OnnxSegmenter(path, output_name="logits")
    seg = OnnxSegmenter(path, weed_class=5)
    with pytest.raises(SegmentationModelError, match="weed_class 5 is not one of the model's 2 classes"):
        seg.weed_mask(_squares(8, [])[0], 0.01)


MISSION = {
    "name": "onnx",
    "budget_s": 40.0,
    "field": {"synthetic": {"seed": 2, "size_m": [20.0, 20.0], "n_patches": 3}},
    "gp": {"grid_cells": 32},
}


def test_a_mission_with_the_onnx_segmentation_maps_as_the_labels_do(tmp_path, capsys):
    """The simulator's frames are label colours (weed red, crop green, soil black), where the
    R > G model marks what the label segmentation marks: the two missions make the same map."""
    red_over_green(tmp_path / "weed.onnx")
    maps = {}
    for kind in ("labels", "onnx"):
        camera = {"segmentation": kind} | ({"onnx": {"model": "weed.onnx"}} if kind == "onnx" else {})
        path = tmp_path / f"{kind}.yaml"
        path.write_text(yaml.safe_dump({**MISSION, "camera": camera}))
        out = tmp_path / kind
        assert main(["run", str(path), "--output-dir", str(out), "--quiet"]) == 0
        (run,) = out.iterdir()
        maps[kind] = np.load(run / "maps.npz")["posterior_mean"]
    np.testing.assert_allclose(maps["onnx"], maps["labels"], atol=1e-6)


def test_mission_file_errors_for_the_segmentation(tmp_path, capsys):
    cases = [
        ({"segmentation": "onnx"}, "segmentation 'onnx' needs 'onnx: {model: PATH.onnx}'"),
        ({"segmentation": "onnx", "onnx": {"model": "nope.onnx"}}, "no ONNX model file"),
        ({"segmentation": "sift"}, "camera.segmentation"),
        ({"exg": {"row_spacing_m": 0.0}}, "camera.exg.row_spacing_m"),
        ({"segmentation": "onnx", "onnx": {"model": "m.onnx", "threshold": 2}}, "camera.onnx.threshold"),
    ]
    for camera, needle in cases:
        path = tmp_path / "mission.yaml"
        path.write_text(yaml.safe_dump({**MISSION, "camera": camera}))
        assert main(["validate", str(path)]) == 2
        err = " ".join(capsys.readouterr().err.split())
        assert needle in err and "Traceback" not in err, err


def test_validate_runs_the_model_on_a_frame_and_refuses_a_class_it_does_not_have(tmp_path, capsys):
    red_over_green(tmp_path / "m.onnx")  # two classes
    path = tmp_path / "mission.yaml"
    camera = {"segmentation": "onnx", "onnx": {"model": "m.onnx", "weed_class": 5}, "resolution_px": 64}
    path.write_text(yaml.safe_dump({**MISSION, "camera": camera}))
    assert main(["validate", str(path)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "camera.onnx: weed_class 5 is not one of the model's 2 classes (run on a 64 x 64 px frame" in err, err
    assert main(["run", str(path), "--output-dir", str(tmp_path / "runs"), "--quiet"]) == 2
    assert not (tmp_path / "runs").exists()  # refused before anything was made or flown


def test_a_model_that_fails_in_flight_leaves_gaps_and_the_mission_comes_home(tmp_path):
    """A model that fails on every frame (one validate could not catch: it runs on the probe, not
    on these frames) is each frame's gap; after camera.max_failed_frames in a row the mission ends
    ("camera failed"), lands, and writes its summary."""
    import json
    from dataclasses import replace

    import flights

    from agent.camera.onnx_seg import OnnxSegmenter
    from agent.camera.segmenters import SegmentedCamera
    from agent.config import parse_mission
    from agent.report import summarize

    mission = parse_mission({**MISSION, "camera": {"max_failed_frames": 4}})
    flight = flights.flight(mission)
    seg = OnnxSegmenter(red_over_green(tmp_path / "m.onnx"), weed_class=5)  # fails at each frame
    flown = flights.fly(replace(flight, camera=SegmentedCamera(flight.camera, seg)), journal_dir=tmp_path)
    result, journal = flown.result, flown.journal
    assert result.stop_reason == "camera failed"
    lines = [json.loads(x) for x in (journal.path / "log.jsonl").read_text().splitlines()]
    gaps = [r for r in lines if r.get("kind") == "step" and r.get("frame_skipped")]
    assert len(gaps) == 4 and all("weed_class 5 is not one of the model's 2 classes" in r["note"] for r in gaps)
    summary = summarize(result, mission.budget_s)
    assert summary["stop_reason"] == "camera failed" and summary["budget_used_s"] < mission.budget_s
    assert flight.vehicle.alt_m == 0.0  # home and landed
