"""``scenes.open3d_import``: the project's packages import Open3D without its Plotly helpers and Dash, which
load when a helper is first called."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHECK = """
import sys
import app, fusion, scenes
assert "open3d" in sys.modules and "dash" not in sys.modules, sorted(m for m in sys.modules if "dash" in m)
import open3d as o3d
figure = o3d.visualization.get_plotly_fig([o3d.geometry.TriangleMesh.create_box()])
assert "dash" in sys.modules
print(type(figure).__name__, len(figure.data))
"""


def test_the_packages_import_open3d_without_dash_until_a_plotly_helper_is_called() -> None:
    out = subprocess.run([sys.executable, "-c", CHECK], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["Figure", "1"]
