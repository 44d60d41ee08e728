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
