"""export_real.py in an export-only environment: a Hugging Face SegFormer with DMS id2label names is exported in a
subprocess where Open3D, scenes, fusion and pyvista cannot be imported, and the ONNX file runs in this package
with the same logits as PyTorch. Needs the training extra (torch, transformers), like
test_segmentation_training.py: in CI a missing extra fails, elsewhere the tests skip."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CI"):
    import torch
    import transformers
else:
    torch = pytest.importorskip("torch")
    transformers = pytest.importorskip("transformers")

from segmentation import SegFormer  # noqa: E402
from segmentation.dms import DMS_NAMES, DMS_SHORTNAMES  # noqa: E402
from segmentation.segformer import INPUT_NAME, OUTPUT_NAME, pixel_values  # noqa: E402
from segmentation.training.export_real import segformer_class_names  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BLOCKED = ("open3d", "scenes", "fusion", "pyvista")
RUN_BLOCKED = f"""
import runpy, sys
class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {BLOCKED!r}:
            raise ImportError(f"{{name}} is not installed in an export-only environment")
        return None
sys.meta_path.insert(0, Blocker())
sys.argv = ["export_real", *sys.argv[1:]]
runpy.run_module("segmentation.training.export_real", run_name="__main__")
"""


def tiny_segformer(folder: Path, id2label: dict[int, str]) -> transformers.SegformerForSemanticSegmentation:
    torch.manual_seed(0)
    config = transformers.SegformerConfig(
        hidden_sizes=[8, 16, 16, 16], depths=[1, 1, 1, 1], num_attention_heads=[1, 1, 1, 1], sr_ratios=[8, 4, 2, 1],
        decoder_hidden_size=16, num_labels=len(id2label), id2label=id2label,
        label2id={n: i for i, n in id2label.items()})
    model = transformers.SegformerForSemanticSegmentation(config).eval()
    model.save_pretrained(folder)
    return model


def export_blocked(checkpoint: Path, out: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", RUN_BLOCKED, "segformer", str(checkpoint), "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_blocker_stops_the_heavy_stack(tmp_path: Path) -> None:
    code = RUN_BLOCKED.split("sys.argv")[0] + "import scenes\n"
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and "not installed in an export-only environment" in done.stderr


def test_export_real_segformer_runs_without_the_project_stack_and_matches_torch(tmp_path: Path) -> None:
    model = tiny_segformer(tmp_path / "hf", dict(enumerate(DMS_NAMES)))
    done = export_blocked(tmp_path / "hf", tmp_path / "sf.onnx")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "57 class names from id2label" in done.stdout
    sf = SegFormer(tmp_path / "sf.onnx", threads=1)
    assert sf.class_names == list(DMS_SHORTNAMES) and sf.n_classes == 57 and sf.input_hw is None
    rgb = np.random.default_rng(0).integers(0, 256, (72, 104, 3), dtype=np.uint8)  # not the traced size
    x = pixel_values(rgb, 72, 104)
    (got,) = sf.session.run([OUTPUT_NAME], {INPUT_NAME: x})
    with torch.no_grad():
        ref = model(pixel_values=torch.from_numpy(x)).logits.numpy()
    assert got.shape == ref.shape == (1, 57, 18, 26)
    np.testing.assert_allclose(got, ref, atol=1e-4)
    probs = sf(rgb)
    assert probs.shape == (72, 104, 57)
    np.testing.assert_allclose(probs.sum(axis=2), 1, atol=1e-5)


def test_placeholder_labels_give_no_class_names_and_dms_names_give_shortnames() -> None:
    assert segformer_class_names({i: f"LABEL_{i}" for i in range(5)}, 5) is None
    assert segformer_class_names({0: "Wood, tree", 1: "Sky", 2: "sponge"}, 3) == ["treewood", "sky", "sponge"]
