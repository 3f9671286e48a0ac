"""An install without the optional extras: the default mission still flies and writes its plots, and
what needs an extra is refused in one line naming the extra to install, before anything is written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from agent.extras import EXTRAS, MissingExtraError, available, missing, require

ROOT = Path(__file__).resolve().parents[2]
EVERY_EXTRA = sorted({m for modules in EXTRAS.values() for m in modules})

# An interpreter start-up hook that makes the extras' libraries unimportable, as in an install of the
# core dependencies alone.
BLOCKER = """
import os, sys
from importlib.abc import MetaPathFinder

BLOCKED = set(os.environ["WEEDMAP_TEST_BLOCK"].split(","))


class _Absent(MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, _Absent())
"""


def _core_only(tmp_path: Path, *args: str) -> tuple[int, str]:
    """Run the CLI without the extras' libraries: its exit status and what it printed."""
    hook = tmp_path / "hook"
    hook.mkdir(exist_ok=True)
    (hook / "sitecustomize.py").write_text(BLOCKER)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(hook), str(ROOT)]), WEEDMAP_TEST_BLOCK=",".join(EVERY_EXTRA))
    env["COLUMNS"] = "200"
    done = subprocess.run(
        [sys.executable, "-m", "agent.cli", *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    return done.returncode, done.stdout + done.stderr


def test_require_returns_an_installed_library() -> None:
    assert require("rasterio", "a test").__name__ == "rasterio"
    assert available("ray") and missing("gis") == []


def test_require_names_the_extra_of_a_missing_library(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import of it now fails as if it were absent
    with pytest.raises(MissingExtraError, match=r"an ONNX model needs onnxruntime.*weedmap-agent\[onnx\]"):
        require("onnxruntime", "an ONNX model")


def test_a_library_outside_the_extras_is_refused_as_a_programming_error() -> None:
    with pytest.raises(ValueError, match="belongs to no extra"):
        require("numpy", "a test")
    with pytest.raises(ValueError, match="unknown extra"):
        missing("everything")


def test_the_default_mission_flies_and_plots_without_the_extras(tmp_path: Path) -> None:
    rc, said = _core_only(tmp_path, "run", "--output-dir", str(tmp_path / "runs"), "--quiet")
    assert rc == 0, said
    assert "Traceback" not in said
    (run_dir,) = (tmp_path / "runs").iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "map complete"
    for plot in ("trajectory.png", "posterior.png", "metrics.png"):
        assert (run_dir / plot).stat().st_size > 0, plot
    assert "GIS export skipped" in said and "weedmap-agent[gis]" in said
    assert not (run_dir / "weed_mean.tif").exists()

    rc, said = _core_only(tmp_path, "export", str(run_dir))
    assert rc == 2 and "the GIS export needs rasterio" in said and "weedmap-agent[gis]" in said


def test_an_area_a_sweep_and_mavsdk_name_their_extra(tmp_path: Path) -> None:
    rc, said = _core_only(tmp_path, "validate", str(ROOT / "examples" / "missions" / "farm_plan.yaml"))
    assert rc == 2 and "a mission area (area:) needs rasterio" in said and "weedmap-agent[gis]" in said

    out = tmp_path / "sweep"
    rc, said = _core_only(
        tmp_path, "sweep", str(ROOT / "examples" / "sweeps" / "local_step_000.yaml"), "--out", str(out)
    )
    assert rc == 2 and "a sweep needs ray" in said and "weedmap-agent[lab]" in said
    assert not out.exists()

    rc, said = _core_only(tmp_path, "run", "--backend", "mavsdk", "--connect", "udpin:127.0.0.1:9", "--quiet")
    assert rc == 2 and "autopilot.backend: mavsdk needs mavsdk" in said and "weedmap-agent[mavsdk]" in said
    assert "Traceback" not in said
