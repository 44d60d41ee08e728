"""The material library: shipped priors are a fresh fit of the measured data; bad library files are refused."""
import json

import numpy as np
import pytest

from inference.data.make_materials import build
from inference.errors import InputError
from inference.library import (SPLIT_BLOCK, default_library, fit_friction_prior, fit_part, heldout_blocks,
                               heldout_samples, library_from_dict, load_library, measured_samples)


def test_shipped_priors_equal_a_fresh_fit_of_the_measured_data():
    lib = default_library()
    measured = [m for m in lib.materials if m.measured]
    assert len(measured) == 12
    for m in measured:
        fresh = fit_friction_prior(measured_samples(m.name), "")
        assert m.friction.mean == pytest.approx(fresh.mean, abs=1e-6)
        assert m.friction.std == pytest.approx(fresh.std, abs=1e-6)
        assert m.friction.n == fresh.n
    assert build() == json.loads(json.dumps(lib.to_dict()))


def test_measured_data_has_all_10694_values():
    lib = default_library()
    assert sum(len(measured_samples(m.name)) for m in lib.materials if m.measured) == 10694


def test_fit_and_heldout_parts_are_disjoint_and_cover_the_file():
    x = measured_samples("ice")
    fit = fit_part(np.arange(len(x)))
    held = np.concatenate(heldout_blocks(np.arange(len(x))))
    assert len(np.intersect1d(fit, held)) == 0
    assert len(fit) + len(held) == len(x)
    assert all(len(r) <= SPLIT_BLOCK for r in heldout_samples("ice"))


def test_unmeasured_materials_have_broad_priors():
    lib = default_library()
    for m in lib.materials:
        if not m.measured:
            assert m.friction.std >= 0.15 and "unmeasured" in m.friction.source


def test_aliases_map_dms_shortnames_to_materials():
    amap = default_library().alias_map()
    lib = default_library()
    assert amap["stone"] == lib.index("rocks")
    assert amap["tile"] == lib.index("flooring")
    assert amap["rubber"] == lib.index("hard_rubber")
    assert amap["ice"] == lib.index("ice")


def _good():
    return default_library().to_dict()


@pytest.mark.parametrize("mutate,message", [
    (lambda d: d["materials"][0].pop("friction"), "missing field 'friction'"),
    (lambda d: d["materials"][1]["friction"].update(std=0.0), "std must be"),
    (lambda d: d["materials"][1]["friction"].update(std=-0.1), "std must be"),
    (lambda d: d["materials"].append(dict(d["materials"][0])), "duplicate material name"),
    (lambda d: d["materials"][2].update(color=[0, 0, 300]), "color"),
    (lambda d: d.update(materials=[]), "empty"),
    (lambda d: d.update(version=99), "version"),
])
def test_bad_library_files_get_one_clear_error(tmp_path, mutate, message):
    d = _good()
    mutate(d)
    p = tmp_path / "lib.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match=message) as e:
        load_library(p)
    assert str(p) in str(e.value)


def test_user_library_file_round_trips(tmp_path):
    p = tmp_path / "lib.json"
    p.write_text(json.dumps(_good()))
    assert load_library(p) == default_library()
    p.write_bytes(b"\xef\xbb\xbf" + json.dumps(_good()).encode())  # saved by a Windows editor: a byte-order mark
    assert load_library(p) == default_library()


def test_library_file_not_json_or_missing(tmp_path):
    p = tmp_path / "lib.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_library(p)
    with pytest.raises(InputError, match="not found"):
        load_library(tmp_path / "missing.json")
    with pytest.raises(InputError, match="materials"):
        library_from_dict([1, 2])
