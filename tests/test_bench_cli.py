"""The bench's command line: a section run with --only updates the results file instead of replacing it."""
import json
import sys
import types

import bench.__main__ as bench_main


def test_only_replaces_its_section_and_keeps_the_others_and_the_notes(tmp_path, monkeypatch):
    fake = types.ModuleType("bench_fake_section")
    fake.run = lambda: [{"name": "answer", "value": 42, "unit": ""}]
    monkeypatch.setitem(sys.modules, "bench_fake_section", fake)
    monkeypatch.setattr(bench_main, "SECTIONS", ["bench_fake_section"])
    out = tmp_path / "results.json"
    out.write_text(json.dumps({"sections": {"other": {"rows": []}, "bench_fake_section": {"rows": []}},
                               "notes": ["kept"]}))
    assert bench_main.main(["--only", "bench_fake_section", "--out", str(out)]) == 0
    results = json.loads(out.read_text())
    assert set(results["sections"]) == {"other", "bench_fake_section"} and results["notes"] == ["kept"]
    assert results["sections"]["bench_fake_section"]["rows"][0]["value"] == 42
    assert bench_main.main(["--out", str(out)]) == 0  # the whole bench writes the file afresh
    assert set(json.loads(out.read_text())["sections"]) == {"bench_fake_section"}


def test_a_commands_peak_memory_is_its_own_not_its_parents(tmp_path):
    """bench.peak reports the command's own high-water mark: a script touching 200 MB started from a process
    that holds 600 MB reports about 200 MB (a child's ru_maxrss would count the 600), and its exit status
    passes through."""
    import subprocess
    from pathlib import Path

    import numpy as np

    held = np.ones(600 * 2 ** 20 // 8)  # noqa: F841 - the parent's memory, resident while the child runs
    script = tmp_path / "use.py"
    script.write_text("import sys, numpy as np\na = np.ones(200 * 2 ** 20 // 8)\nsys.exit(3)\n")
    out = tmp_path / "peak.txt"
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-m", "bench.peak", str(out), str(script)], cwd=root)
    assert proc.returncode == 3
    peak_mib = int(out.read_text()) / 1024
    assert 200 < peak_mib < 450, peak_mib
