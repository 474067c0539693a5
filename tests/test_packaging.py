"""A built wheel (what `pip install .` installs) runs a scenario from any directory: the models
and scenarios ship inside the package."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.relative_to(ROOT / "src").parts) for p in (ROOT / "src" / "rain_twin").rglob("__init__.py")
             for p in [p.parent]}
    assert found <= listed, sorted(found - listed)


def test_a_built_wheel_runs_gap_passage_from_anywhere(tmp_path):
    wheel_dir, site, elsewhere = tmp_path / "wheel", tmp_path / "site", tmp_path / "elsewhere"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(wheel_dir), str(ROOT)], capture_output=True, text=True, timeout=300,
                           cwd=tmp_path)
    assert build.returncode == 0, build.stderr
    (whl,) = wheel_dir.glob("rain_twin-*.whl")
    names = zipfile.ZipFile(whl).namelist()
    assert {"rain_twin/models/rain2.xml", "rain_twin/models/arena/arena.xml",
            "rain_twin/scenario/builtin/gap_passage.toml"} <= set(names)
    with zipfile.ZipFile(whl) as z:
        z.extractall(site)                   # what pip install puts in site-packages
    elsewhere.mkdir()
    env = dict(os.environ, MUJOCO_GL="egl", PYTHONPATH=str(site))
    probe = subprocess.run([sys.executable, "-c", "import rain_twin.core.names as n; print(n.MODELS_DIR)"],
                           capture_output=True, text=True, env=env, cwd=elsewhere, timeout=60)
    assert Path(probe.stdout.strip()) == site / "rain_twin" / "models", probe.stderr
    run = subprocess.run([sys.executable, "-m", "rain_twin.apps.cli", "scenario", "gap_passage", "--localization",
                          "truth", "--duration", "2", "--no-progress", "--no-render", "--out", "run"],
                         capture_output=True, text=True, env=env, cwd=elsewhere, timeout=300)
    assert run.returncode == 0, run.stderr
    assert json.loads((elsewhere / "run" / "summary.json").read_text())["sim_time_s"] > 1.9
