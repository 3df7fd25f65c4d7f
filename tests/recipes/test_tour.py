import subprocess
import sys
from pathlib import Path

from PIL import Image

ROOT = Path(__file__).resolve().parents[2]


def test_tour_runs_and_writes_a_picture(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "recipes" / "tour.py"),
            "--out",
            str(tmp_path),
            "--episodes",
            "1",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    ).stdout
    assert "RobotGraph('panda', T=3, nodes=42, spatial_edges=36, temporal_edges=28" in out
    assert "RobotGraph('aloha', T=3, nodes=36, spatial_edges=30, temporal_edges=24" in out
    assert out.count("success=True") >= 2
    assert "== lift_ball" in out and (tmp_path / "lift_ball.png").exists()
    picture = Image.open(tmp_path / "panda.png")
    assert picture.size == (640, 480)
